"""Throughput benchmarks (`mcrr bench ...`): human table by default, JSON lines with --json."""
from __future__ import annotations

import json
import time

import numpy as np


def print_rows(rows: list[dict], as_json: bool) -> None:
    if as_json:
        from .serialization import finite_or_none
        for row in rows:
            print(json.dumps(finite_or_none(row), allow_nan=False), flush=True)
        return
    if not rows:
        return
    keys = list(rows[0])
    widths = [max(len(k), *(len(_fmt(r[k])) for r in rows)) for k in keys]
    print("  ".join(k.ljust(w) for k, w in zip(keys, widths)))
    for r in rows:
        print("  ".join(_fmt(r[k]).ljust(w) for k, w in zip(keys, widths)))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.1f}" if abs(v) >= 100 else f"{v:.4g}"
    return str(v)


def bench_env(map_name: str, batch: int, steps: int, seed: int = 0) -> dict:
    """Env steps per second (copies x steps / s) with uniformly random legal actions,
    observation and state construction included; warm-up (compilation) excluded."""
    from .env.combat_env import CombatEnv
    from .env.scripted import random_legal

    env = CombatEnv(map_name, batch_size=batch, seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(10):
        env.step(random_legal(env.last_obs, rng))
    n_calls = max(steps // batch, 20)
    start = time.perf_counter()
    for _ in range(n_calls):
        env.step(random_legal(env.last_obs, rng))
    elapsed = time.perf_counter() - start
    return {"bench": "env", "map": env.map.name, "batch": batch,
            "env_steps_per_s": round(n_calls * batch / elapsed, 1)}


def bench_train(variant: str, map_name: str, iterations: int, seed: int = 0) -> dict:
    """End-to-end training throughput at the default ratio: per iteration, collect
    episodes_per_iteration (8) episodes from 16 simulator copies running continuously, then one
    TD update on a batch of 32 episodes (+ the contrastive update every T_d), as in training.
    Exploration at epsilon 0.5."""
    import torch

    from .learn.config import RunSection, TrainConfig
    from .learn.iteration import run_task_iteration
    from .learn.learner import Learner
    from .learn.model import MCRRModel
    from .learn.trainer import TaskSlot
    from .env.maps import get_map
    cfg = TrainConfig(run=RunSection(variant=variant, source_tasks=[map_name], seed=seed,
                                     series=get_map(map_name).series)).validate()
    cfg.train.buffer_episodes = 256
    torch.set_num_threads(cfg.run.threads)
    torch.manual_seed(seed)
    model = MCRRModel(cfg.model, cfg.flags)
    learner = Learner(model, cfg.train, seed=seed)
    slot = TaskSlot(0, map_name, cfg)
    z = torch.eye(cfg.model.task_dim)[0] if cfg.flags.task_rep else None
    rng = np.random.default_rng(seed)
    tc = cfg.train
    while slot.buffer.size < tc.batch_episodes:
        slot.collector.collect(model, z, 1.0, tc.episodes_per_iteration, slot.buffer)

    def iteration() -> dict:
        return run_task_iteration(slot, model, learner, z, 0.5, tc, rng)[0]

    for _ in range(3):
        iteration()
    start = time.perf_counter()
    steps = lengths = 0.0
    for _ in range(iterations):
        stats = iteration()
        steps += stats["env_steps"]
        lengths += stats["length"]
    elapsed = time.perf_counter() - start
    return {"bench": "train", "variant": variant, "map": map_name, "iterations": iterations,
            "env_steps_per_s": round(steps / elapsed, 1), "iterations_per_s": round(iterations / elapsed, 2),
            "s_per_iteration": round(elapsed / iterations, 4), "mean_episode_length": round(lengths / iterations, 1)}
