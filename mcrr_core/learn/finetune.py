"""Fine-tuning on one unseen task (the paper's Figure 2): two training runs of the same network
and settings on the task, one starting from the multi-task weights and the task's fitted
representation ("role-aided initialisation"), one from scratch. Each arm's greedy win-rate curve
is read back from its metrics log; `viz_app/finetune.py` plots them."""

from __future__ import annotations

import copy
import csv
import io
import json
from pathlib import Path

from ..atomic_io import write_text_atomic
from ..metrics_log import win_rate_curve
from .config import config_from_dict
from .loading import load_trained
from .trainer import Trainer

INIT_ARM, SCRATCH_ARM = "role-aided initialisation", "from scratch"


def curves_of(run_dir: Path, task: str) -> list[tuple[int, float]]:
    """[(env steps, greedy win rate on task)] of every evaluation in run_dir/metrics.jsonl."""
    return win_rate_curve(run_dir, task)


def default_out(checkpoint: str | Path, task: str) -> Path:
    return Path(f"runs/finetune-{load_trained(checkpoint).name}-{task}")


def finetune(
    checkpoint: str | Path,
    task: str,
    out: str | Path,
    *,
    steps: int,
    eval_interval: int,
    seed: int = 0,
    init_epsilon: float | None = None,
    log=print,
    device=None,
) -> dict | None:
    """Trains both arms under out/init and out/scratch and writes out/curves.json and curves.csv.

    init_epsilon: the initialised arm's constant exploration (None: the config's eps_end; it
    already has a policy, and annealing from 1.0 would overwrite it with random-play data); the
    scratch arm keeps the config's schedule. Returns the curves.json content, or None when a
    signal stopped an arm (no curves are written then). device: where both arms' networks
    run (None: the CPU)."""
    init = load_trained(checkpoint)
    init.check_task(task)
    out = Path(out)
    base = copy.deepcopy(init.cfg.to_dict())
    base["run"].update(source_tasks=[task], total_env_steps=steps, seed=seed, init_from="")
    base["train"].update(eval_interval_steps=eval_interval, save_buffers=False)
    init_eps = base["train"].get("eps_end", 0.05) if init_epsilon is None else init_epsilon
    arms = {
        INIT_ARM: (
            dict(base["run"], init_from=str(init.path), name="init"),
            dict(base["train"], eps_start=init_eps, eps_end=init_eps),
        ),
        SCRATCH_ARM: (dict(base["run"], name="scratch"), base["train"]),
    }
    curves = {}
    for label, (run_section, train_section) in arms.items():
        cfg = config_from_dict(dict(base, run=run_section, train=train_section))
        run_dir = out / run_section["name"]
        log(f"finetune: {label} on {task} for {steps:,} steps -> {run_dir}")
        trainer = Trainer(cfg, run_dir, device=device)
        trainer.train()
        if trainer.stopped_by:  # interrupted: stop here, not go on to the next arm
            log(f"finetune: stopped by {trainer.stopped_by} during the {label} arm; no curves written")
            return None
        curves[label] = curves_of(run_dir, task)
    written = {"task": task, "checkpoint": str(init.path), "init_epsilon": init_eps, "curves": curves}
    write_text_atomic(out / "curves.json", json.dumps(written))
    table = io.StringIO(newline="")
    w = csv.writer(table)
    w.writerow(["arm", "env_steps", "win_rate"])
    for label, points in curves.items():
        w.writerows([label, s, v] for s, v in points)
    write_text_atomic(out / "curves.csv", table.getvalue())
    return written
