"""One trial of a sweep in one process (a Ray worker, or any process): start the run folder
fresh when it holds no resume state, else resume it (Trainer.resume), and train to the budget.
No Ray here: the Ray task in ray_runner.py calls run_trial.

A trial killed part-way (its worker's process dies) is run again by the same call: it resumes
from its last resume state; the run folder drops the metric records written after that state
(RunFolder.trim_metrics), so no env step is logged twice.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

FAILED = "sweep-failed.txt"  # the one-line error of a trial that raised; removed when it runs again


def trial_budget(until: int, total_env_steps: int) -> int:
    """Env steps a trial trains to: the sweep's `until`, or the config's total when smaller."""
    return min(until, total_env_steps)


def resume_env_steps(run_dir: str | Path) -> int | None:
    """Env steps of a run folder's resume state (None when it has none)."""
    resume = Path(run_dir) / "resume"
    if not (resume / "manifest.json").exists():  # written last: the state is complete
        return None
    try:
        value = json.loads((resume / "train_state.json").read_text()).get("env_steps")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, int) else None


def config_difference(saved: dict, wanted: dict, where: str = "") -> str | None:
    """The first field (SECTION.FIELD) where two config dicts differ, run.threads aside."""
    for key in sorted(set(saved) | set(wanted)):
        name = f"{where}.{key}".lstrip(".")
        if name == "run.threads":
            continue
        a, b = saved.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found = config_difference(a, b, name)
            if found:
                return found
        elif a != b:
            return f"{name} = {a!r} there, {b!r} in the sweep"
    return None


def check_same_config(run_dir: Path, saved: dict, wanted: dict) -> None:
    """A trial resumes only the run its sweep file describes: a folder holding a run of another
    config (the sweep file changed since) would compare runs that differ in more than the grid."""
    found = config_difference(saved, wanted)
    if found:
        raise ValueError(
            f"{run_dir}: its resume state is of another config ({found}); "
            f"give the sweep another name or --out, or remove the folder"
        )


def run_trial(config_path: str, overrides: list[str], run_dir: str, until: int, threads: int = 1, log=print) -> dict:
    """Train one trial to its budget; {"trial", "env_steps", "budget", "action"}, where action
    is "skipped" (already at its budget), "started" or "resumed"."""
    from ..learn.config import load_config
    from ..learn.run_folder import RunFolder
    from ..learn.trainer import Trainer

    run_dir = Path(run_dir)
    cfg = load_config(config_path, overrides)
    budget = trial_budget(until, cfg.run.total_env_steps)
    steps = resume_env_steps(run_dir)
    if steps is not None and steps >= budget:
        return {"trial": run_dir.name, "env_steps": steps, "budget": budget, "action": "skipped"}
    (run_dir / FAILED).unlink(missing_ok=True)
    command = ["mcrr", "sweep", f"trial {run_dir}", f"pid {os.getpid()}"]
    try:
        if RunFolder(run_dir).has_resume_state():
            trainer = Trainer.resume(run_dir, log=log, command=command, threads=threads)
            try:
                check_same_config(run_dir, trainer.cfg.to_dict(), cfg.to_dict())
            except ValueError:
                trainer.run_folder.unlock()
                raise
            action = "resumed"
        else:
            cfg.run.threads = threads
            # a trial killed before its first resume state left metric records of that attempt:
            # the trial starts again from step 0 (restart clears them)
            trainer = Trainer(cfg, run_dir, log=log, command=command, restart=True)
            action = "started"
        trainer.train(until_env_steps=budget)
    except Exception as e:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / FAILED).write_text(f"{type(e).__name__}: {e}\n")
        raise
    return {"trial": run_dir.name, "env_steps": trainer.env_steps, "budget": budget, "action": action}
