"""Start positions: each side in a formation, agents on the left, enemies on the right.

SMAC's maps place the groups at fixed points; ours are generated (our choice, documented in
docs/simulator.md): a grid of up to `ROWS` units per column, 1.2 apart,
melee units in the front column, medivacs at the back, centred at x = width/4 (agents) and
3*width/4 (enemies), with a seeded group offset in y (+-1.5) and per-unit jitter (+-0.3).
The two groups start 16 apart, well outside each other's sight range (9).
"""

from __future__ import annotations

import numpy as np

ROWS = 5
SPACING = 1.2
GROUP_JITTER_Y = 1.5
UNIT_JITTER = 0.3
FRONT_RANK = {"zealot": 0, "marine": 1, "marauder": 1, "stalker": 1, "medivac": 2}


def formation_offsets(units: list[str], facing: float) -> np.ndarray:
    """[n, 2] offsets from the group centre; facing=+1 means the enemy is to the east."""
    order = sorted(range(len(units)), key=lambda k: (FRONT_RANK[units[k]], k))
    n = len(units)
    n_cols = (n + ROWS - 1) // ROWS
    offsets = np.zeros((n, 2))
    for slot, k in enumerate(order):
        col, row = divmod(slot, ROWS)
        rows_in_col = min(ROWS, n - col * ROWS)
        offsets[k, 0] = facing * ((n_cols - 1) / 2 - col) * SPACING
        offsets[k, 1] = (row - (rows_in_col - 1) / 2) * SPACING
    return offsets


def spawn_positions(
    rng: np.random.Generator,
    n_copies: int,
    ally_offsets: np.ndarray,
    enemy_offsets: np.ndarray,
    width: float,
    height: float,
) -> np.ndarray:
    """[n_copies, N+M, 2] start positions, drawn from rng in a fixed order."""
    centres = np.array([[width / 4, height / 2], [3 * width / 4, height / 2]])
    out = []
    for side, offsets in enumerate((ally_offsets, enemy_offsets)):
        group_dy = rng.uniform(-GROUP_JITTER_Y, GROUP_JITTER_Y, size=(n_copies, 1))
        jitter = rng.uniform(-UNIT_JITTER, UNIT_JITTER, size=(n_copies, len(offsets), 2))
        p = centres[side] + offsets[None] + jitter
        p[..., 1] += group_dy
        out.append(p)
    return np.concatenate(out, axis=1)


def mirror_enemies(positions: np.ndarray, n_agents: int, width: float) -> np.ndarray:
    """positions [n, N+M, 2] with enemy k placed at the mirror image (x -> width - x) of agent k:
    an exactly mirrored start, for maps with the same units in the same order on both sides."""
    out = positions.copy()
    out[:, n_agents:, 0] = width - positions[:, :n_agents, 0]
    out[:, n_agents:, 1] = positions[:, :n_agents, 1]
    return out
