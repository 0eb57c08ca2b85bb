"""Feature layouts shared by the simulator and the networks.

Every task of every series uses the same widths, so one network runs on 3m, 10m_vs_12m, 2s3z
and MMM2. Only the *counts* (agents N, enemies M, entities E = N-1+M, target slots S) differ.

Per-agent observation (entity-structured form of SMAC's flat observation):
    obs_move      [B, N, MOVE_DIM]            can move north, south, east, west
    obs_own       [B, N, OWN_DIM]             health/max, shield/max, unit-type one-hot
    obs_entities  [B, N, E, ENTITY_DIM]       other allies (global ally order, self skipped),
                                              then enemies (global enemy order)
    obs_entity_mask [B, N, E] bool            True where the entity is visible (in sight, alive,
                                              observer alive); features are zero elsewhere
    avail_actions [B, N, N_BASIC_ACTIONS + S] bool
    prev_action   [B, N, PREV_ACTION_DIM]     last action: one-hot over the six basic actions
                                              plus one "targeted" flag (which target is carried by
                                              the entity feature TARGETED_LAST)
Target slots: slot_entity [N, S] int64 (static per map) gives, for agent i and targeted action
slot j (action 6 + j), the index into that agent's entity list, or -1 where the slot addresses
no entity (always unavailable). Attack slots address enemies; a medivac's slots address allies.

Global state (for the mixer):
    state_env    [B, STATE_ENV_DIM]           fraction of the step limit used
    state_ally   [B, N, STATE_ENTITY_DIM]     health, cooldown (energy for medivacs), x, y
                                              (relative to map centre, /half-width), shield, type
    state_enemy  [B, M, STATE_ENTITY_DIM]     health, 0, x, y, shield, type
    state_ally_alive [B, N] bool, state_enemy_alive [B, M] bool
"""

UNIT_TYPES = ("marine", "marauder", "medivac", "stalker", "zealot")  # one global vocabulary
N_UNIT_TYPES = len(UNIT_TYPES)

# Actions (SMAC layout)
NOOP, STOP, MOVE_N, MOVE_S, MOVE_E, MOVE_W = range(6)
N_BASIC_ACTIONS = 6
PREV_ACTION_DIM = N_BASIC_ACTIONS + 1  # basic one-hot + "targeted" flag

MOVE_DIM = 4
OWN_DIM = 2 + N_UNIT_TYPES  # health, shield, type one-hot

# Entity feature columns
ENT_VISIBLE = 0
ENT_IS_ENEMY = 1
ENT_TARGETABLE = 2  # my targeted action on this entity is available now
ENT_DIST = 3  # distance / sight range
ENT_DX = 4  # dx / sight range
ENT_DY = 5  # dy / sight range
ENT_HEALTH = 6  # health / max
ENT_SHIELD = 7  # shield / max (0 for units without shields)
ENT_TYPE = 8  # unit-type one-hot occupies ENT_TYPE .. ENT_TYPE + N_UNIT_TYPES - 1
ENT_TARGETED_LAST = ENT_TYPE + N_UNIT_TYPES  # I attacked/healed this entity last step
ENTITY_DIM = ENT_TARGETED_LAST + 1  # 14

STATE_ENV_DIM = 1
# State entity columns (same width for allies and enemies)
ST_HEALTH, ST_COOLDOWN, ST_X, ST_Y, ST_SHIELD = range(5)
ST_TYPE = 5
STATE_ENTITY_DIM = ST_TYPE + N_UNIT_TYPES  # 10

# Inputs of the agent network's own-MLP: [obs_move, obs_own, prev_action]
AGENT_OWN_INPUT_DIM = MOVE_DIM + OWN_DIM + PREV_ACTION_DIM  # 18
