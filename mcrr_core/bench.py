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


def _device_column(device) -> dict:
    """{"device": name} for a benchmark given a device, else nothing (the rows without --device)."""
    return {} if device is None else {"device": str(device)}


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
    return {"bench": "env", "map": env.map.name, "batch": batch, "env_steps_per_s": round(n_calls * batch / elapsed, 1)}


def bench_train(variant: str, map_name: str, iterations: int, seed: int = 0, device=None) -> dict:
    """End-to-end training throughput at the default ratio: per iteration, collect
    episodes_per_iteration (8) episodes from 16 simulator copies running continuously, then one
    TD update on a batch of 32 episodes (+ the contrastive update every T_d), as in training.
    Exploration at epsilon 0.5. device: where the networks run (None: the CPU; the row then
    has no "device" column)."""
    import torch

    from .env.maps import get_map
    from .learn.config import RunSection, TrainConfig
    from .learn.iteration import run_task_iteration
    from .learn.learner import Learner
    from .learn.model import MCRRModel
    from .learn.trainer import TaskSlot

    cfg = TrainConfig(
        run=RunSection(variant=variant, source_tasks=[map_name], seed=seed, series=get_map(map_name).series)
    ).validate()
    cfg.train.buffer_episodes = 256
    torch.set_num_threads(cfg.run.threads)
    torch.manual_seed(seed)
    model = MCRRModel(cfg.model, cfg.flags).to("cpu" if device is None else device)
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
    return {
        "bench": "train",
        "variant": variant,
        "map": map_name,
        **_device_column(device),
        "iterations": iterations,
        "env_steps_per_s": round(steps / elapsed, 1),
        "iterations_per_s": round(iterations / elapsed, 2),
        "s_per_iteration": round(elapsed / iterations, 4),
        "mean_episode_length": round(lengths / iterations, 1),
    }


def bench_train_config(
    config: str, iterations: int, seed: int | None = None, overrides: list[str] = (), epsilon: float = 0.5, device=None
) -> list[dict]:
    """Training throughput of a real config: its source tasks, task_repeats, envs_per_task,
    episodes_per_iteration (the ratio of updates to episodes), batch, widths, variant, TD and
    role settings, as `mcrr train` runs them. The MATTAR stage is skipped (orthogonal task
    representations stand in for the trained ones; they change no cost). Buffers are first
    filled with random-play episodes to one batch, one round is run untimed, then
    ``iterations`` rounds (a round: each source task's task_repeats iterations) are timed at
    exploration ``epsilon``. One row per source task (its iterations, env steps/s while its
    iterations ran, mean seconds per update and per collection) and an "all" row, which also
    gives env steps per CPU second of this process (on a machine shared with other work, the
    wall clock counts their time too; the process's CPU time counts its own work). device:
    where the networks run (None: the CPU, and no "device" column)."""
    import torch

    from .learn.config import load_config
    from .learn.iteration import run_task_iteration
    from .learn.learner import Learner
    from .learn.model import MCRRModel
    from .learn.trainer import TaskSlot
    from .learn.transfer import orthogonal_task_representations

    cfg = load_config(config, list(overrides))
    if seed is not None:
        cfg.run.seed = seed
    tc, tasks = cfg.train, cfg.run.source_tasks
    torch.set_num_threads(cfg.run.threads)
    torch.manual_seed(cfg.run.seed)
    model = MCRRModel(cfg.model, cfg.flags).to("cpu" if device is None else device)
    learner = Learner(model, tc, seed=cfg.run.seed, n_tasks=len(tasks))
    slots = [TaskSlot(k, name, cfg) for k, name in enumerate(tasks)]
    reps = orthogonal_task_representations(len(tasks), cfg.model.task_dim, cfg.run.seed) if cfg.flags.task_rep else None
    z = [None if reps is None else reps[k] for k in range(len(tasks))]
    rng = np.random.default_rng(cfg.run.seed + 17)
    for slot in slots:
        while slot.buffer.size < tc.batch_episodes:
            slot.collector.collect(model, z[slot.index], 1.0, tc.episodes_per_iteration, slot.buffer)
    round_slots = [slot for slot, n in zip(slots, tc.task_repeats or [1] * len(slots)) for _ in range(n)]

    update_s = [0.0] * len(slots)
    update = learner.update

    def timed_update(*args, task: int = 0, **kwargs):
        start = time.perf_counter()
        out = update(*args, task=task, **kwargs)
        update_s[task] += time.perf_counter() - start
        return out

    learner.update = timed_update

    def one_round(record: bool) -> None:
        for slot in round_slots:
            start = time.perf_counter()
            stats, losses = run_task_iteration(slot, model, learner, z[slot.index], epsilon, tc, rng)
            if record:
                seconds[slot.index] += time.perf_counter() - start
                steps[slot.index] += stats["env_steps"]
                counts[slot.index] += 1
                updates[slot.index] += losses is not None

    seconds, steps, counts, updates = [0.0] * len(slots), [0] * len(slots), [0] * len(slots), [0] * len(slots)
    one_round(record=False)
    update_s[:] = [0.0] * len(slots)
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(iterations):
        one_round(record=True)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    rows = []
    for slot in slots:
        k = slot.index
        rows.append(
            {
                "bench": "train",
                "config": str(config),
                "variant": cfg.run.variant,
                "task": slot.name,
                **_device_column(device),
                "iterations": counts[k],
                "env_steps_per_s": round(steps[k] / seconds[k], 1),
                "s_per_update": round(update_s[k] / max(1, updates[k]), 4),
                "s_per_collection": round((seconds[k] - update_s[k]) / counts[k], 4),
            }
        )
    rows.append(
        {
            "bench": "train",
            "config": str(config),
            "variant": cfg.run.variant,
            "task": "all",
            **_device_column(device),
            "iterations": iterations,
            "env_steps_per_s": round(sum(steps) / elapsed, 1),
            "s_per_update": round(sum(update_s) / max(1, sum(updates)), 4),
            "s_per_collection": round((elapsed - sum(update_s)) / sum(counts), 4),
            "env_steps_per_cpu_s": round(sum(steps) / cpu, 1),
            "cpu_s_per_round": round(cpu / iterations, 3),
        }
    )
    return rows
