"""The same scripted agents on SMAX (JaxMARL's SMAC re-implementation), for docs/simulator.md.

docs/simulator.md compares our simulator with SMAX where SMAX has the map. SMAX needs JAX, which
the project does not depend on, so this runs in its own environment:

    python3.11 -m venv /tmp/smaxenv && /tmp/smaxenv/bin/pip install jaxmarl==0.2.0
    /tmp/smaxenv/bin/python tools/smax_compare.py 3m 8m 5m_vs_6m 10m_vs_11m 2s3z 3s5z

Agents: SMAX's own heuristic in "closest" mode (attack the closest enemy in range, else walk
toward one), i.e. the enemy's policy mirrored, and uniformly random legal actions. The
counterpart here, against the same heuristic on the step clock under the simulator's default
rules: `mcrr play MAP --policy closest --opponent smax_heuristic --opponent-decides step
--episodes 256 --json` (and `--policy random`); docs/simulator.md, "Compared with SMAX under the
default rules", has both sides.
Prints win rate and the fraction of the enemies' health removed (SMAX's return without the
win bonus of 1).
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
from jaxmarl import make
from jaxmarl.environments.smax import map_name_to_scenario
from jaxmarl.environments.smax.heuristic_enemy import create_heuristic_policy, get_heuristic_policy_initial_state


def evaluate(map_name: str, policy_name: str, episodes: int = 256, seed: int = 0) -> tuple[float, float]:
    env = make("HeuristicEnemySMAX", scenario=map_name_to_scenario(map_name))
    heuristic = create_heuristic_policy(env._env, 0, shoot=True, attack_mode="closest")
    n_agents = env.num_allies

    def act(key, policy_state, state):
        if policy_name == "closest":
            unit_obs = env.get_all_unit_obs(state)
            obs = jnp.stack([unit_obs[a] for a in env.agents])
            return jax.vmap(heuristic)(jax.random.split(key, n_agents), policy_state, obs)
        avail = env.get_avail_actions(state)
        legal = jnp.stack([avail[a] for a in env.agents])  # [N, A]
        logits = jnp.where(legal > 0, 0.0, -jnp.inf)
        return jax.random.categorical(key, logits), policy_state

    def episode(key):
        key, reset_key = jax.random.split(key)
        _, state = env.reset(reset_key)
        policy_state = jax.tree.map(lambda *xs: jnp.stack(xs), *([get_heuristic_policy_initial_state()] * n_agents))

        def step(carry, _):
            key, state, policy_state, done, ret = carry
            key, act_key, step_key = jax.random.split(key, 3)
            actions, policy_state = act(act_key, policy_state, state)
            _, state, reward, dones, _ = env.step(step_key, state, {a: actions[i] for i, a in enumerate(env.agents)})
            ret = ret + jnp.where(done, 0.0, reward[env.agents[0]])
            return (key, state, policy_state, done | dones["__all__"], ret), None

        carry, _ = jax.lax.scan(step, (key, state, policy_state, False, 0.0), None, length=env.max_steps)
        return carry[4]

    returns = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(seed), episodes))
    won = returns > 1.5  # a win adds 1 to at most 1 of health removed
    health_removed = jnp.where(won, returns - 1.0, returns)
    return float(won.mean()), float(health_removed.mean())


if __name__ == "__main__":
    for name in sys.argv[1:] or ["3m"]:
        for policy in ("closest", "random"):
            win, removed = evaluate(name, policy)
            print(f"SMAX {name:12s} {policy:8s} win rate {win:.3f}, enemy health removed {removed:.3f}", flush=True)
