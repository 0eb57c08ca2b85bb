"""The colours of roles, agents and teams: one palette for the Rerun recordings and the dashboard.

Both draw on a dark background, so a role cluster, an agent or a team has the same colour in the
viewer and in the web app:

* ``CLUSTER`` -- role cluster c is ``CLUSTER[c % 10]`` in every episode and every recording (the
  trace's cluster labels are matched step to step, so a colour is one role). No red: red means enemy.
* ``AGENTS`` -- agent i is ``AGENTS[i % 16]`` in per-agent series (16 distinct colours, enough for
  the largest maps).
* teams -- ``ALLY`` / ``ENEMY`` (attention bars, enemy units), ``ENEMY_FILL`` (the dashboard's
  enemy markers, edged in ``ENEMY``), ``HEAL`` (medivac heals), ``DEAD`` (dead units, blanked
  rows), ``NO_CLUSTER`` (an agent without a cluster label).

Hex strings are what Plotly takes; ``rgba()`` and the ``*_rgba`` helpers give the RGBA uint8
arrays Rerun takes.
"""

from __future__ import annotations

import numpy as np

CLUSTER: tuple[str, ...] = (
    "#4cc9f0",
    "#f72585",
    "#ffd166",
    "#06d6a0",
    "#b388ff",
    "#ff9f1c",
    "#90be6d",
    "#4895ef",
    "#e0aaff",
    "#80ffdb",
)
CLUSTER_NAMES: tuple[str, ...] = (
    "sky blue",
    "magenta",
    "yellow",
    "green",
    "lavender",
    "orange",
    "olive",
    "blue",
    "lilac",
    "mint",
)
AGENTS: tuple[str, ...] = CLUSTER + ("#f4a261", "#2ec4b6", "#c77dff", "#ffafcc", "#a8dadc", "#e9c46a")

ALLY = "#58a6ff"
ENEMY = "#ff6b6b"
ENEMY_FILL = "#8f98a3"
HEAL = "#3fb950"
DEAD = "#4a5361"
NO_CLUSTER = "#8b949e"


def rgba(hex_colour: str, alpha: int = 255) -> np.ndarray:
    """ "#rrggbb" -> RGBA uint8 [4]."""
    h = hex_colour.lstrip("#")
    if len(h) != 6:
        raise ValueError(f"colour {hex_colour!r}: expected #rrggbb")
    return np.array([int(h[k : k + 2], 16) for k in (0, 2, 4)] + [alpha], np.uint8)


CLUSTER_RGBA = np.stack([rgba(c) for c in CLUSTER])  # [10, 4]
AGENTS_RGBA = np.stack([rgba(c) for c in AGENTS])  # [16, 4]


def cluster_hex(c: int) -> str:
    return NO_CLUSTER if c < 0 else CLUSTER[c % len(CLUSTER)]


def agent_hex(i: int) -> str:
    return AGENTS[i % len(AGENTS)]


def cluster_rgba(labels) -> np.ndarray:
    """RGBA uint8 [..., 4] for cluster labels [...]: c -> CLUSTER[c % 10], -1 -> NO_CLUSTER."""
    labels = np.asarray(labels, dtype=np.int64)
    out = CLUSTER_RGBA[np.mod(labels, len(CLUSTER))]
    out[labels < 0] = rgba(NO_CLUSTER)
    return out


def agent_rgba(agents) -> np.ndarray:
    """RGBA uint8 [..., 4] for agent indices [...]."""
    return AGENTS_RGBA[np.mod(np.asarray(agents, dtype=np.int64), len(AGENTS))]
