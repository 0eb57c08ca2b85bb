"""The runs of a report: which method each checkpoint is (its variant, or a trial of it),
what its own training evaluations say, and its evaluation on every task of its series."""

from __future__ import annotations

import json
from dataclasses import asdict

from ..env.maps import maps_of_series
from ..learn.evaluation import evaluate_checkpoint, fell_below_best, mean_win_rate, values_above_bound
from ..learn.loading import load_trained
from ..metrics_log import evaluation_records
from .evaluation_cache import EvaluationCache, evaluation_key

# Config fields in which runs of one method may differ and still count as its seeds; runs of a
# variant that differ in any other field are a method of their own (a hyperparameter trial).
NOT_A_SETTING = {
    "run.name",
    "run.seed",
    "run.total_env_steps",
    "run.threads",
    "run.variant",
    "task_rep.cache_dir",
    "train.eval_interval_steps",
    "train.eval_episodes",
    "train.save_interval_steps",
    "train.save_buffers",
    "train.resume_exact",
}


def run_setting(cfg) -> dict[str, str]:
    """'section.field' -> JSON value of the config fields that define a method (not NOT_A_SETTING;
    for updet not its source task either: UPDeT-b/-m are made of single-source runs)."""
    skip = NOT_A_SETTING | ({"run.source_tasks"} if cfg.run.variant == "updet" else set())
    return {
        f"{section}.{name}": json.dumps(value)
        for section, fields in asdict(cfg).items()
        for name, value in fields.items()
        if f"{section}.{name}" not in skip
    }


def label_methods(results: list[dict]) -> None:
    """Sets r["method"]: the variant, or, for runs of a variant whose setting differs from the
    variant's most common one in the report (the first on a tie), the variant and the fields it
    changes, e.g. 'mcrr (train.td_lambda=0.6)': such runs are compared, not averaged as seeds."""
    settings: dict[tuple, dict[str, dict]] = {}
    for r in results:
        if "setting" in r:
            settings.setdefault((r["series"], r["variant"]), {}).setdefault(r["checkpoint"], r["setting"])
    labels = {}
    for (_series, variant), by_run in settings.items():
        groups: dict[tuple, list[str]] = {}
        for run, setting in by_run.items():
            groups.setdefault(tuple(sorted(setting.items())), []).append(run)
        reference = dict(max(groups, key=lambda g: len(groups[g])))
        for group, runs in groups.items():
            changed = [f"{k}={v}" for k, v in group if reference.get(k) != v]
            for run in runs:
                labels[run] = f"{variant} ({', '.join(changed)})" if changed else variant
    for r in results:
        r["method"] = labels.get(r["checkpoint"], r["variant"])


def method_of(r: dict) -> str:
    return r.get("method", r["variant"])


def training_eval_summary(metrics: list[dict] | None) -> dict:
    """From a checkpoint's metric log (its parsed metrics.jsonl, ``Checkpoint.metrics``): the best
    mean greedy source win rate over its training evaluations, where it was reached, and the
    last one ({} if the run has no evaluations); and, if an evaluation found a first-step Q_tot
    above the largest episode return (values_above_bound), the first step where one did."""
    records = evaluation_records(metrics or [])
    if not records:
        return {}
    tasks = list(records[-1]["eval"])
    means = [(mean_win_rate({t: r["eval"][t] for t in tasks if t in r["eval"]}), r["env_steps"]) for r in records]
    best, best_step = max(means, key=lambda m: m[0])
    summary = {"train_eval_best": best, "train_eval_best_step": best_step, "train_eval_last": means[-1][0]}
    diverged = [r["env_steps"] for r in records if values_above_bound(r["eval"])]
    if diverged:
        summary["train_values_diverged_step"] = diverged[0]
    return summary


def collapsed(first: dict) -> bool:
    """Whether a run ended far below its best training evaluation (a late collapse)."""
    best, last = first.get("train_eval_best"), first.get("train_eval_last")
    return best is not None and best > 0 and fell_below_best(best, last)


def evaluate_runs(run_dirs, episodes=32, seeds=(0, 1, 2), cache_path=None, log=print) -> list[dict]:
    """One result row per checkpoint and task of its series (source and unseen), each from the
    evaluation cache when it holds that evaluation (see evaluation_cache.py), else measured."""
    cache = EvaluationCache(cache_path)
    results = []
    for run in run_dirs:
        loaded = load_trained(run)
        run_fields = {
            "checkpoint": str(loaded.path),
            "name": loaded.name,
            "variant": loaded.cfg.run.variant,
            "series": loaded.series,
            "training_seed": loaded.cfg.run.seed,
            "sources": ",".join(loaded.source_tasks),
            "setting": run_setting(loaded.cfg),
            "env_steps": (loaded.checkpoint.provenance or {}).get("steps", {}).get("env_steps"),
            **training_eval_summary(loaded.checkpoint.metrics),
        }
        for task in [m.name for m in maps_of_series(loaded.series)]:
            row = dict(run_fields, task=task, kind=loaded.task_kind(task))
            if not loaded.has_task_rep(task):
                results.append(dict(row, win_rate=None, win_rate_std=None, note="not fitted (mcrr transfer)"))
                continue
            key = evaluation_key(loaded, task, episodes, seeds)
            if key not in cache:
                log(f"evaluating {loaded.name} on {task} ({episodes} episodes x {len(seeds)} seeds)")
                r = evaluate_checkpoint(loaded, task, episodes=episodes, seeds=seeds)
                cache.put(key, {"win_rate": r["win_rate"], "win_rate_std": r["win_rate_std"], "return": r["return"]})
            results.append(dict(row, **cache[key]))
    label_methods(results)
    return results
