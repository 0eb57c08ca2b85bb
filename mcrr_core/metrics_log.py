"""The one reader of a run's metric log, metrics.jsonl: one JSON object per greedy evaluation
({"env_steps", "iterations", "updates", "eval": {task: result}, "losses", "task_losses",
"task_steps", ...}), appended by training (learn/run_folder.py) and copied into each checkpoint.
Torn lines of an interrupted append are skipped (atomic_io.parse_jsonl)."""

from __future__ import annotations

import json
from pathlib import Path

from .atomic_io import read_jsonl

METRICS = "metrics.jsonl"


def read_metrics(run_dir: str | Path) -> list[dict]:
    """Every record of ``run_dir``'s metrics.jsonl ([] when the run has none yet)."""
    path = Path(run_dir) / METRICS
    return read_jsonl(path) if path.exists() else []


def evaluation_records(records: list[dict]) -> list[dict]:
    """The records that hold an evaluation."""
    return [r for r in records if isinstance(r, dict) and r.get("eval")]


def read_evaluations(run_dir: str | Path) -> tuple[list[str], list[dict]]:
    """(source tasks in the run's order, evaluation records) of a run directory's or a
    checkpoint's metrics.jsonl; a ValueError naming the file when it has none."""
    path = Path(run_dir) / METRICS
    if not path.exists():
        raise ValueError(f"{path}: no metrics.jsonl (expected a run directory or a checkpoint)")
    records = evaluation_records(read_metrics(run_dir))
    if not records:
        raise ValueError(f"{path}: no evaluation records yet")
    tasks = list(records[-1]["eval"])
    for config in (Path(run_dir) / "config.json", Path(run_dir) / "model" / "config.json"):
        if config.exists():  # the run's own task order (evaluations are stored sorted)
            order = json.loads(config.read_text()).get("source_tasks", [])
            tasks = [t for t in order if t in tasks] + [t for t in tasks if t not in order]
            break
    return tasks, records


def win_rate_curve(run_dir: str | Path, task: str) -> list[tuple[int, float]]:
    """(env steps, greedy win rate on ``task``) of each evaluation of a run."""
    return [(r["env_steps"], r["eval"][task]["win_rate"]) for r in read_evaluations(run_dir)[1] if task in r["eval"]]
