"""Scripted policies for the agents' side (for demos, tests and baselines), vectorised over copies.

`focus_fire`: attack the weakest enemy in shoot range (medivacs: heal the most damaged ally in
range); with nothing in range, walk east toward the enemy's side.
`closest`: keep attacking last step's target while it lives and stays in shoot range, else attack
the closest enemy in shoot range, else walk toward the closest enemy in sight, else east (SMAX's
heuristic, with its target kept). It is not the built-in AI's mirror: it decides on the agents'
clock, fires only within the agents' shoot range (6) and moves with move actions; `ai` is the
mirror.
`hold`: `closest` that stops instead of walking once an enemy is in sight (it lets the enemy come;
with the map field idle_agents_attack the stopped agents fire on its arrival).
`random_legal`: uniformly random among the available actions.
`ai`: the built-in AI itself plays the agents (CombatEnv(..., agents_follow_ai=True)), with the
map's own policy and clock; the actions it is given (stop) are only recorded.

Every policy maps (observation, env, rng) to [B, N] legal actions; SCRIPTED_POLICIES names them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .combat_env import CombatEnv, Observation
from .layout import (
    ENT_DIST,
    ENT_DX,
    ENT_DY,
    ENT_HEALTH,
    ENT_IS_ENEMY,
    ENT_TARGETED_LAST,
    MOVE_E,
    MOVE_N,
    MOVE_S,
    MOVE_W,
    N_BASIC_ACTIONS,
    STOP,
)


def random_legal_actions(avail: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """avail [B, N, A] bool -> [B, N] uniformly random legal actions."""
    score = rng.random(avail.shape)
    score[~avail] = -1.0
    return score.argmax(-1)


def random_legal(obs: Observation, rng: np.random.Generator) -> np.ndarray:
    return random_legal_actions(obs.avail_actions, rng)


def focus_fire(obs: Observation, slot_entity: np.ndarray) -> np.ndarray:
    """[B, N] actions of the focus-fire script. slot_entity [N, S] from the env."""
    avail = obs.avail_actions  # [B, N, 6+S]
    health = obs.obs_entities[..., ENT_HEALTH]  # [B, N, E]
    n_agents = slot_entity.shape[0]
    agent_index = np.arange(n_agents)[:, None]
    slot_health = health[:, agent_index, np.maximum(slot_entity, 0)]  # [B, N, S]
    slot_ok = avail[..., N_BASIC_ACTIONS:] & (slot_health < 1.0 + 1e-6)
    slot_score = np.where(slot_ok, -slot_health, -np.inf)
    best_slot = slot_score.argmax(-1)  # [B, N]
    has_target = np.isfinite(slot_score.max(-1))
    actions = np.where(avail[..., MOVE_E], MOVE_E, STOP)
    actions = np.where(has_target, N_BASIC_ACTIONS + best_slot, actions)
    return np.where(avail[..., 0] & ~avail[..., STOP], 0, actions)


def closest(obs: Observation, slot_entity: np.ndarray, hold_in_sight: bool = False) -> np.ndarray:
    """[B, N] actions of the closest-target script (medivacs: heal the closest ally in range); the
    target of last step's attack stays the target while it can be attacked.
    hold_in_sight: stop, instead of walking toward it, when an enemy is in sight but not in range."""
    avail = obs.avail_actions  # [B, N, 6+S]
    entities = obs.obs_entities  # [B, N, E, F]
    n_agents = slot_entity.shape[0]
    agent_index = np.arange(n_agents)[:, None]
    slot_entities = entities[:, agent_index, np.maximum(slot_entity, 0)]  # [B, N, S, F]
    slot_avail = avail[..., N_BASIC_ACTIONS:]
    slot_dist = np.where(slot_avail, slot_entities[..., ENT_DIST], np.inf)  # [B, N, S]
    kept = slot_avail & (slot_entities[..., ENT_TARGETED_LAST] > 0)  # last step's target
    best_slot = np.where(kept.any(-1), kept.argmax(-1), slot_dist.argmin(-1))
    has_target = np.isfinite(slot_dist.min(-1))
    enemy_seen = obs.obs_entity_mask & (entities[..., ENT_IS_ENEMY] > 0)  # [B, N, E]
    seen_dist = np.where(enemy_seen, entities[..., ENT_DIST], np.inf)
    nearest = seen_dist.argmin(-1)[..., None]
    dx = np.take_along_axis(entities[..., ENT_DX], nearest, 2)[..., 0]
    dy = np.take_along_axis(entities[..., ENT_DY], nearest, 2)[..., 0]
    toward = np.where(np.abs(dx) >= np.abs(dy), np.where(dx > 0, MOVE_E, MOVE_W), np.where(dy > 0, MOVE_N, MOVE_S))
    actions = np.where(np.isfinite(seen_dist.min(-1)), STOP if hold_in_sight else toward, MOVE_E)
    actions = np.where(has_target, N_BASIC_ACTIONS + best_slot, actions)
    legal = np.take_along_axis(avail, actions[..., None], 2)[..., 0]
    actions = np.where(legal, actions, STOP)
    return np.where(avail[..., 0] & ~avail[..., STOP], 0, actions)


SCRIPTED_POLICIES = {
    "focus_fire": lambda obs, env, rng: focus_fire(obs, env.slot_entity),
    "closest": lambda obs, env, rng: closest(obs, env.slot_entity),
    "hold": lambda obs, env, rng: closest(obs, env.slot_entity, hold_in_sight=True),
    "random": lambda obs, env, rng: random_legal(obs, rng),
    "ai": lambda obs, env, rng: np.where(obs.avail_actions[..., STOP], STOP, 0),
}


@dataclass
class ScriptedOutcome:
    """One finished episode per simulator copy, all [B]."""

    won: np.ndarray
    lost: np.ndarray  # the agents defeated while the enemies were not
    truncated: np.ndarray  # ended by the step limit
    episode_return: np.ndarray
    length: np.ndarray
    dead_allies: np.ndarray
    dead_enemies: np.ndarray
    health_removed: np.ndarray  # fraction of the enemies' hp + shields removed


def play_scripted(env: CombatEnv, policy_name: str, rng: np.random.Generator) -> ScriptedOutcome:
    """Play one episode in every copy of env (built with auto_reset=False) with a named policy
    ("ai" needs an env built with agents_follow_ai=True). A copy that neither wins nor loses
    draws: a time-out, or both sides defeated in the same game loop."""
    if (policy_name == "ai") != env.agents_follow_ai:
        raise ValueError(
            f"policy {policy_name!r}: the built-in AI plays the agents exactly when "
            f"the env has agents_follow_ai=True (it has {env.agents_follow_ai})"
        )
    policy = SCRIPTED_POLICIES[policy_name]
    B = env.batch_size
    flags, counts = (lambda: np.zeros(B, dtype=bool)), (lambda: np.zeros(B, dtype=np.int64))
    out = ScriptedOutcome(
        won=flags(),
        lost=flags(),
        truncated=flags(),
        episode_return=np.zeros(B),
        length=counts(),
        dead_allies=counts(),
        dead_enemies=counts(),
        health_removed=np.zeros(B),
    )
    enemy_max = (env.units.hp_max + env.units.shield_max)[env.n_agents :].sum()
    obs = env.reset()
    done = np.zeros(B, dtype=bool)
    while not done.all():
        actions = policy(obs, env, rng)
        actions[done] = np.where(obs.avail_actions[done, :, STOP], STOP, 0)  # finished copies idle
        res = env.step(actions)
        obs = res.obs
        ending = res.done & ~done
        out.won[ending] = res.won[ending]
        enemies_left = (env.alive[:, env.n_agents :] & ~env.units.healer[env.n_agents :]).any(1)
        out.lost[ending] = (res.terminated & ~res.won & enemies_left)[ending]
        out.truncated[ending] = res.truncated[ending]
        out.episode_return[ending] = res.episode_return[ending]
        out.length[ending] = res.episode_length[ending]
        out.dead_allies[ending] = res.dead_allies[ending]
        out.dead_enemies[ending] = res.dead_enemies[ending]
        enemy_left = (env.hp + env.shield)[:, env.n_agents :].sum(1)
        out.health_removed[ending] = 1.0 - enemy_left[ending] / enemy_max
        done |= res.done
    return out
