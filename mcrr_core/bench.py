"""Throughput benchmarks (`mcrr bench ...`): human table by default, JSON lines with --json."""
from __future__ import annotations

import json
import time

import numpy as np


def print_rows(rows: list[dict], as_json: bool) -> None:
    if as_json:
        for row in rows:
            print(json.dumps(row), flush=True)
        return
    if not rows:
        return
    keys = list(rows[0])
    widths = [max(len(k), *(len(_fmt(r[k])) for r in rows)) for k in keys]
    print("  ".join(k.ljust(w) for k, w in zip(keys, widths)))
    for r in rows:
        print("  ".join(_fmt(r[k]).ljust(w) for k, w in zip(keys, widths)))


def _fmt(v) -> str:
    return f"{v:,.1f}" if isinstance(v, float) else str(v)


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
