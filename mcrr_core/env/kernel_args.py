"""The argument bundles of the compiled step and observe kernels (kernels.py).

numba compiles functions of namedtuples of arrays and scalars (each field typed on its own), so
the kernels take four bundles instead of some fifty positional arrays:

    UnitTable   the static per-unit parameters of one map, [U] arrays (index u: agents 0..N-1,
                then enemies N..U-1)
    SimState    the mutable state of every copy, [B, U] arrays ([B, U, 2] positions, [B] steps and
                random streams); CombatEnv owns the arrays, the kernels write them in place
    StepRules   the rules of one simulator: the map's switches and SMAC's constants, scalars
    StepOutputs what a step returns per copy, [B], and the kernels' working memory

Field order is part of the compiled signature, not of the meaning; code reads fields by name.
"""

from __future__ import annotations

from collections import namedtuple

UnitTable = namedtuple(
    "UnitTable",
    [
        "type_id",
        "hp_max",
        "shield_max",
        "armor",
        "armored",
        "bio",
        "air",
        "hits_air",
        "damage",
        "bonus_vs_armored",
        "hits",
        "weapon_cooldown",
        "weapon_range",
        "speed",
        "radius",
        "healer",
        "heal_rate",
        "heal_hp_per_energy",
        "energy_max",
        "energy_regen",
    ],
)

SimState = namedtuple(
    "SimState",
    [
        "pos",  # [B, U, 2] float64
        "hp",
        "shield",
        "energy",
        "cooldown",  # [B, U] game seconds until the weapon is ready (<= 0: ready)
        "alive",  # [B, U] bool
        "since_damage",  # [B, U] seconds since the unit last took damage (shield regeneration)
        "order",  # [B, U] int64 ORDER_* (kernels.py)
        "target",  # [B, U] int64 unit index or -1
        "move_point",  # [B, U, 2]
        "steps",  # [B] int64 env steps of the episode
        "last_action",  # [B, N] int64
        "rng",  # [B] uint64: each copy's own random stream (cooldown jitter, unit order)
    ],
)

StepRules = namedtuple(
    "StepRules",
    [
        "destination",  # [2] where the enemies' AI walks (the agents' spawn centre)
        "agent_destination",  # [2] where the agents walk when the AI plays them (the enemies' centre)
        "hold_position",
        "chase_by_moving",  # the AI's policy (maps.OPPONENTS)
        "opponent_period",  # the AI decides every this many game loops
        "agents_follow_ai",  # the built-in AI also plays the agents' side (`mcrr play --policy ai`)
        "idle_agents_attack",
        "unit_separation",
        "cooldown_jitter",
        "random_unit_order",
        "width",
        "height",
        "limit",
        "loops_per_step",
        "dt",  # seconds per game loop
        "sight",
        "move_amount",
        "shield_regen_delay",
        "shield_regen_rate",
        "min_damage",
        "death_value",
        "win_value",
        "reward_scale",
    ],
)

StepOutputs = namedtuple(
    "StepOutputs",
    [
        "reward",
        "terminated",
        "truncated",
        "won",
        "dead_allies",
        "dead_enemies",  # [B]
        "scratch_pos",  # [B, U, 2] working memory: next positions, collision pushes
        "unit_order",  # [B, U] int64 working memory: this loop's order of the units
    ],
)
