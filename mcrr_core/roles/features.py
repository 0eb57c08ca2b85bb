"""Per (step, agent) behaviour read from a trace: what each agent did and where it stood.

Everything a role profile averages is computed here once per trace, as [T, N] arrays (T steps,
N agents), from the trace's own arrays (row t of the unit state is the state before step t's
actions, the state the agents decided from):

    kind [T, N] int         action kind (ACTION_KINDS index) of the chosen action
    target [T, N] int       unit index the agent attacks or heals during step t (-1 none)
    focus [T, N] bool       attack on one of the team's most-attacked targets of that step
    hp [T, N] float         (health + shield) / (max health + max shield)
    dist_enemy [T, N]       distance to the nearest living enemy (NaN when none lives)
    dist_centroid [T, N]    distance to the centroid of the living allies
    front [T, N] float      1 closer to the enemy centroid than the team's median living ally,
                            0 not, NaN when no enemy lives
    retreat [T, N] float    move steps only: 1 when the move direction points away from the
                            nearest living enemy (negative component along the line to it), else 0;
                            NaN for other actions or when no enemy lives
    q_chosen [T, N]         Q of the chosen action
    q_margin [T, N]         Q of the chosen action minus the mean Q of the legal actions
    alive [T, N] bool       the agent lives at step t

Only numpy: no torch, no visualisation library.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Action kinds, in the SMAC action layout: 0 no-op, 1 stop, 2..5 move north/south/east/west,
# 6.. targeted (attack an enemy, or heal an ally for a healer)
ACTION_KINDS = ("no_op", "stop", "move_north", "move_south", "move_east", "move_west", "attack", "heal")
MOVE_KINDS = ("move_north", "move_south", "move_east", "move_west")
N_BASIC = 6
ATTACK, HEAL = ACTION_KINDS.index("attack"), ACTION_KINDS.index("heal")
MOVE_DIRECTION = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]])  # north = +y (simulator frame)
HEALER_TYPES = ("medivac",)  # a targeted action of these unit types is a heal


@dataclass
class StepFeatures:
    kind: np.ndarray
    target: np.ndarray
    focus: np.ndarray
    hp: np.ndarray
    dist_enemy: np.ndarray
    dist_centroid: np.ndarray
    front: np.ndarray
    retreat: np.ndarray
    q_chosen: np.ndarray
    q_margin: np.ndarray
    alive: np.ndarray
    agent_type: list  # [N] unit-type name of each agent
    enemy_type: list  # [U] unit-type name of each unit (targets index units)
    unit_team: np.ndarray  # [U]

    @property
    def shape(self) -> tuple[int, int]:
        return self.kind.shape


UNIT_TYPES = ("marine", "marauder", "medivac", "stalker", "zealot")  # env.layout's, for traces without the header list


def type_names(header: dict, unit_type: np.ndarray) -> list[str]:
    vocab = header.get("unit_type_names") if isinstance(header.get("unit_type_names"), list) else list(UNIT_TYPES)
    return [str(vocab[t]) if 0 <= t < len(vocab) else f"type{t}" for t in unit_type]


def step_features(header: dict, arrays: dict) -> StepFeatures:
    action = arrays["action"].astype(np.int64)  # [T, N]
    T, N = action.shape
    team = arrays["unit_team"].astype(np.int64)  # [U]
    names = type_names(header, arrays["unit_type"])
    alive_u = arrays["unit_alive"][:T].astype(bool)  # [T, U]
    alive = alive_u[:, :N]
    pos = arrays["unit_pos"][:T].astype(np.float64)  # [T, U, 2]
    target = arrays["unit_target"][:T, :N].astype(np.int64)  # [T, N]

    # --- action kinds: targeted actions are heals when the target is an ally (or, without a
    # recorded target, when the agent is a healer type), attacks otherwise
    kind = np.minimum(action, N_BASIC).copy()
    targeted = action >= N_BASIC
    healer = np.array([n in HEALER_TYPES for n in names[:N]], bool)[None, :]
    tgt_team = np.where(target >= 0, team[np.clip(target, 0, None)], -1)
    is_heal = targeted & np.where(target >= 0, tgt_team == 0, healer)
    kind[targeted] = ATTACK
    kind[is_heal] = HEAL
    target = np.where(targeted, target, -1)

    # --- focus fire: the team's most-attacked targets of each step (ties all count)
    U = team.shape[0]
    attacking = (kind == ATTACK) & (target >= 0) & alive
    counts = np.zeros((T, U), np.int64)
    tt, ii = np.nonzero(attacking)
    np.add.at(counts, (tt, target[tt, ii]), 1)
    most = counts.max(axis=1, keepdims=True)  # [T, 1]
    focus = attacking & (np.take_along_axis(counts, np.clip(target, 0, None), 1) == most) & (most > 0)

    # --- health
    tot_max = arrays["unit_hp_max"][:N] + arrays["unit_shield_max"][:N]
    hp = (arrays["unit_hp"][:T, :N] + arrays["unit_shield"][:T, :N]) / np.maximum(tot_max[None], 1e-9)

    # --- geometry: nearest living enemy, centroids, front
    enemy = team != 0
    ally_pos, enemy_pos = pos[:, :N], pos[:, enemy]  # [T, N, 2], [T, M, 2]
    e_alive = alive_u[:, enemy]  # [T, M]
    diff = enemy_pos[:, None, :, :] - ally_pos[:, :, None, :]  # [T, N, M, 2]
    d = np.sqrt((diff**2).sum(-1))
    d = np.where(e_alive[:, None, :], d, np.inf)
    any_enemy = e_alive.any(1)  # [T]
    nearest = d.argmin(-1) if d.shape[-1] else np.zeros((T, N), np.int64)
    dist_enemy = np.where(any_enemy[:, None], d.min(-1) if d.shape[-1] else np.inf, np.nan)
    w = alive[..., None].astype(np.float64)
    n_alive = np.maximum(w.sum(1), 1.0)  # [T, 1]
    centroid = (ally_pos * w).sum(1) / n_alive  # [T, 2]
    dist_centroid = np.sqrt(((ally_pos - centroid[:, None]) ** 2).sum(-1))
    ew = e_alive[..., None].astype(np.float64)
    e_centroid = (enemy_pos * ew).sum(1) / np.maximum(ew.sum(1), 1.0)
    d_ec = np.sqrt(((ally_pos - e_centroid[:, None]) ** 2).sum(-1))  # [T, N]
    median = np.array([np.median(d_ec[t, alive[t]]) if alive[t].any() else np.nan for t in range(T)])
    front = np.where(any_enemy[:, None], (d_ec < median[:, None]).astype(np.float64), np.nan)

    # --- retreat: move steps whose direction points away from the nearest living enemy
    is_move = (action >= 2) & (action < N_BASIC)
    direction = MOVE_DIRECTION[np.clip(action - 2, 0, 3)]  # [T, N, 2]
    to_enemy = (
        np.take_along_axis(diff, nearest[..., None, None].repeat(2, -1), 2)[:, :, 0]
        if d.shape[-1]
        else np.zeros((T, N, 2))
    )
    away = ((direction * to_enemy).sum(-1) < 0).astype(np.float64)
    retreat = np.where(is_move & any_enemy[:, None], away, np.nan)

    # --- values
    q = arrays["q"].astype(np.float64)
    legal = arrays["avail"].astype(bool) & np.isfinite(q)
    n_legal = legal.sum(-1)
    mean_legal = np.where(n_legal > 0, np.where(legal, q, 0.0).sum(-1) / np.maximum(n_legal, 1), np.nan)
    q_chosen = arrays["q_chosen"].astype(np.float64)
    return StepFeatures(
        kind=kind,
        target=target,
        focus=focus,
        hp=hp.astype(np.float64),
        dist_enemy=dist_enemy,
        dist_centroid=dist_centroid,
        front=front,
        retreat=retreat,
        q_chosen=q_chosen,
        q_margin=q_chosen - mean_legal,
        alive=alive,
        agent_type=names[:N],
        enemy_type=names,
        unit_team=team,
    )
