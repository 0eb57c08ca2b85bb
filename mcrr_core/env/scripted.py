"""Scripted policies for the agents' side (for demos, tests and baselines), vectorised over copies.

`focus_fire`: attack the weakest enemy in shoot range (medivacs: heal the most damaged ally in
range); with nothing in range, walk east toward the enemy's side. `random_legal`: uniformly
random among the available actions.
"""
from __future__ import annotations

import numpy as np

from .layout import ENT_HEALTH, MOVE_E, N_BASIC_ACTIONS, STOP
from .combat_env import Observation


def random_legal_actions(avail: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """avail [B, N, A] bool -> [B, N] uniformly random legal actions."""
    score = rng.random(avail.shape)
    score[~avail] = -1.0
    return score.argmax(-1)


def random_legal(obs: Observation, rng: np.random.Generator) -> np.ndarray:
    return random_legal_actions(obs.avail_actions, rng)


def focus_fire(obs: Observation, slot_entity: np.ndarray) -> np.ndarray:
    """[B, N] actions of the focus-fire script. slot_entity [N, S] from the env."""
    avail = obs.avail_actions                                    # [B, N, 6+S]
    health = obs.obs_entities[..., ENT_HEALTH]                   # [B, N, E]
    n_agents = slot_entity.shape[0]
    agent_index = np.arange(n_agents)[:, None]
    slot_health = health[:, agent_index, np.maximum(slot_entity, 0)]   # [B, N, S]
    slot_ok = avail[..., N_BASIC_ACTIONS:] & (slot_health < 1.0 + 1e-6)
    slot_score = np.where(slot_ok, -slot_health, -np.inf)
    best_slot = slot_score.argmax(-1)                            # [B, N]
    has_target = np.isfinite(slot_score.max(-1))
    actions = np.where(avail[..., MOVE_E], MOVE_E, STOP)
    actions = np.where(has_target, N_BASIC_ACTIONS + best_slot, actions)
    return np.where(avail[..., 0] & ~avail[..., STOP], 0, actions)
