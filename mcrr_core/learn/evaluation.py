"""Greedy evaluation of a trained checkpoint and the rules that judge a run's evaluations
(collapse, diverging values). Fitting unseen tasks is in transfer.py."""

from __future__ import annotations

import numpy as np

from ..env.combat_env import CombatEnv
from .collector import evaluate_greedy
from .loading import LoadedModel

COLLAPSE_FRACTION = 0.5  # a run whose last evaluation is below this share of its best has collapsed
# a first-step Q_tot above this multiple of the largest episode return is a diverging value; the
# margin covers shield regeneration and healing, which let a real return pass the bound a little
VALUE_BOUND_MARGIN = 1.1


def mean_win_rate(results: dict) -> float:
    """Mean greedy win rate over the tasks of one evaluation ({task: {"win_rate": ...}})."""
    return float(np.mean([r["win_rate"] for r in results.values()]))


def fell_below_best(best: float, last: float) -> bool:
    """The collapse rule shared by training's warning and `mcrr report`."""
    return last < COLLAPSE_FRACTION * best


def value_above_bound(result: dict) -> bool:
    """Whether one task's evaluation (an evaluate_greedy result) has a first-step Q_tot above
    VALUE_BOUND_MARGIN x the largest return an episode can bring: no policy can earn that, so
    the values are diverging (docs/design.md, "Diverging values"). Records that do not carry
    the bound are not judged."""
    return "return_bound" in result and result["q_tot_start"] > VALUE_BOUND_MARGIN * result["return_bound"]


def values_above_bound(results: dict) -> dict[str, float]:
    """{task: first-step Q_tot} for the tasks of one evaluation ({task: result}) whose value is
    above the bound (value_above_bound)."""
    return {task: r["q_tot_start"] for task, r in results.items() if value_above_bound(r)}


def above_bound_text(bound: float) -> str:
    """How a diverged value is named in the progress line and by `mcrr evaluate`."""
    return f"above {VALUE_BOUND_MARGIN:g} x the largest episode return {bound:g}"


def evaluate_checkpoint(loaded: LoadedModel, task: str, episodes: int = 32, seeds=(0,), epsilon: float = 0.0) -> dict:
    """Win rate over `episodes` greedy episodes for each seed (epsilon > 0: epsilon-greedy, as
    training collects); mean and spread over seeds."""
    z = loaded.task_rep(task)
    per_seed = []
    for seed in seeds:
        env = CombatEnv(loaded.cfg.task_map(task), batch_size=episodes, seed=50_000 + seed)
        per_seed.append(evaluate_greedy(loaded.model, env, z, gamma=loaded.cfg.train.gamma, epsilon=epsilon, seed=seed))
    wins = np.array([r["win_rate"] for r in per_seed])
    return {
        "checkpoint": str(loaded.path),
        "variant": loaded.cfg.run.variant,
        "task": task,
        "kind": loaded.task_kind(task),
        "rules": loaded.cfg.task_map(task).describe_rules(),
        "win_rate": float(wins.mean()),
        "win_rate_std": float(wins.std()),
        **{
            k: float(np.mean([r[k] for r in per_seed]))
            for k in ("return", "length", "time_out_rate", "q_tot_start", "discounted_return", "return_bound")
        },
        "action_share": {
            k: float(np.mean([r["action_share"][k] for r in per_seed])) for k in per_seed[0]["action_share"]
        },
        "episodes": episodes,
        "epsilon": epsilon,
        "seeds": list(seeds),
        "per_seed": per_seed,
    }
