"""SMAC's flat observation and state vectors, built from the entity-structured ones.

For compatibility with code written against SMAC's `get_obs()` / `get_state()`:
obs   = [move(4), enemies M x (available, dist, dx, dy, health, shield, type one-hot),
         allies N-1 x (visible, dist, dx, dy, health, shield, type one-hot), own (health, shield, type)]
state = [allies N x (health, cooldown/energy, x, y, shield, type), enemies M x (health, x, y, shield, type)]
Unlike SMAC we always carry the shield channel and the global five-type one-hot (one width for
every map; SMAC drops them on maps without shields or with one unit type).
"""

from __future__ import annotations

import numpy as np

from .combat_env import Observation
from .layout import ENT_DIST, ENT_TARGETABLE, ENT_TARGETED_LAST, ENT_VISIBLE, ST_COOLDOWN


def flat_obs(obs: Observation, n_agents: int) -> np.ndarray:
    """[B, N, obs_size] float32."""
    ent = obs.obs_entities
    allies = ent[:, :, : n_agents - 1]
    enemies = ent[:, :, n_agents - 1 :]
    enemy_feats = np.concatenate(
        [enemies[..., ENT_TARGETABLE : ENT_TARGETABLE + 1], enemies[..., ENT_DIST:ENT_TARGETED_LAST]], axis=-1
    )
    ally_feats = np.concatenate(
        [allies[..., ENT_VISIBLE : ENT_VISIBLE + 1], allies[..., ENT_DIST:ENT_TARGETED_LAST]], axis=-1
    )
    B, N = obs.obs_own.shape[:2]
    return np.concatenate(
        [obs.obs_move, enemy_feats.reshape(B, N, -1), ally_feats.reshape(B, N, -1), obs.obs_own], axis=-1
    )


def flat_state(obs: Observation) -> np.ndarray:
    """[B, state_size] float32."""
    B = obs.state_ally.shape[0]
    enemy = np.delete(obs.state_enemy, ST_COOLDOWN, axis=-1)
    return np.concatenate([obs.state_ally.reshape(B, -1), enemy.reshape(B, -1)], axis=-1)
