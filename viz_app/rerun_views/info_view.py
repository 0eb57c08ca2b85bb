"""The episode's text: header facts and colour legend (episode/info), and the role-profile table
(roles/profiles) when the role profile ran."""

from __future__ import annotations

import rerun as rr

from mcrr_core.replay.trace import Trace

from .. import palette
from .columns import markdown, md_table
from .paths import INFO, ROLE_PROFILES
from .role_names import EpisodeRoles


def outcome(trace: Trace) -> str:
    h = trace.header
    limit = (h.get("map") or {}).get("limit")
    return "won" if h.get("won") else ("time-out" if limit and trace.n_steps >= limit else "lost")


def episode_info_markdown(trace: Trace, caption: str | None = None, roles: EpisodeRoles | None = None) -> str:
    roles = roles or EpisodeRoles()
    h = trace.header
    rows = [
        ("task", f"{h['task']} ({h.get('task_kind', '?')})"),
        ("checkpoint", f"{h['checkpoint']} ({h.get('variant', '?')}, series {h.get('series', '?')})"),
        ("checkpoint path", str(h.get("checkpoint_path", "-"))),
        ("episode", f"{h['episode']} (seed {h['seed']}, epsilon {h.get('epsilon', 0)})"),
        ("outcome", outcome(trace)),
        ("return", f"{h['return']:.3f}"),
        ("steps", str(trace.n_steps)),
        ("agents / enemies", f"{h['n_agents']} / {h['n_enemies']}"),
    ]
    if h.get("task_weights"):
        ws = ", ".join(f"{k} {v:.2f}" for k, v in sorted(h["task_weights"].items(), key=lambda kv: -kv[1]))
        rows.append(("task weights", ws))
    if trace.path is not None:
        rows.append(("trace file", str(trace.path)))
    k = int(h.get("n_clusters") or 0) or len(palette.CLUSTER)
    legend = ", ".join(
        f"r{c}{' ' + roles.names[c] if c in roles.names else ''} = {palette.CLUSTER_NAMES[c % len(palette.CLUSTER)]}"
        for c in range(min(k, 16))
    )
    text = (
        f"## {h['checkpoint']} on {h['task']}, episode {h['episode']}\n\n"
        + md_table(rows, head=("", ""))
        + f"\n\n**Colours**: {legend}; enemies red; heals green; "
        "attention bars: allies blue, enemies red.\n\n**Labels**: `a3 r1` = ally 3 in role cluster 1, "
        "`e5` = enemy 5; hover or select a unit for its full state.\n"
    )
    if caption:
        text += f"\n**Role view**: {caption}\n"
    return text


def log_episode_info(
    trace: Trace, rec: rr.RecordingStream, caption: str | None = None, roles: EpisodeRoles | None = None
) -> None:
    rec.log(INFO, markdown(episode_info_markdown(trace, caption, roles)), static=True)


def log_role_profiles(rec: rr.RecordingStream, roles: EpisodeRoles) -> None:
    """roles/profiles: the role-profile table; without a profile, the reason."""
    text = roles.table_markdown if roles.table_markdown else f"No role profiles: {roles.error or 'not computed'}."
    rec.log(ROLE_PROFILES, markdown("### Role profiles\n\n" + text), static=True)
