"""`mcrr sweep --status DIR`: per trial of each sweep under DIR, its env steps of the budget,
its last greedy evaluation (mean source win rate, from metrics.jsonl) and its state:

    done         the resume state is at the budget
    running      a process holds the run folder's lock (run.lock)
    failed       the last attempt raised (its error in sweep-failed.txt)
    paused       a resume state short of the budget, nobody training it
    not started  no resume state yet

The budget of each trial is in DIR/<sweep>.sweep.json, written when the sweep starts (beside the
trial folders, not among them: `mcrr report DIR/<sweep>/*` reads trial folders only). No Ray.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
from pathlib import Path

from ..learn.run_folder import LOCK
from ..metrics_log import evaluation_records, read_metrics
from .trial import FAILED, resume_env_steps

SWEEP_RECORD = ".sweep.json"  # DIR/<sweep>.sweep.json: {"name", "sweep_file", "config", "until",
#                          "trials": {name: {"budget", "overrides"}}}


def record_path(out: str | Path, sweep_name: str) -> Path:
    return Path(out) / f"{sweep_name}{SWEEP_RECORD}"


def mean_win_rate(results: dict) -> float:
    """Mean greedy win rate over the source tasks of one evaluation ({task: {"win_rate": ...}})."""
    return sum(r["win_rate"] for r in results.values()) / len(results)


def lock_held(run_dir: Path) -> bool:
    """True when another process holds run_dir/run.lock (a trial is training there)."""
    path = run_dir / LOCK
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return True
        raise
    finally:
        os.close(fd)  # closing releases a lock taken here
    return False


def trial_status(run_dir: Path, budget: int) -> dict:
    steps = resume_env_steps(run_dir)
    evals = evaluation_records(read_metrics(run_dir)) if run_dir.exists() else []
    last = evals[-1] if evals else None
    if lock_held(run_dir):
        state = "running"
    elif steps is not None and steps >= budget:
        state = "done"
    elif (run_dir / FAILED).exists():
        state = "failed: " + (run_dir / FAILED).read_text().strip()
    elif steps is not None:
        state = "paused"
    else:
        state = "not started"
    return {
        "trial": run_dir.name,
        "env_steps": steps or 0,
        "budget": budget,
        "state": state,
        "eval_env_steps": last["env_steps"] if last else None,
        "mean_win_rate": mean_win_rate(last["eval"]) if last else None,
    }


def sweep_status(out: str | Path) -> list[dict]:
    """One row per trial of every sweep recorded under `out` (DIR or DIR/<sweep>)."""
    out = Path(out)
    own = record_path(out.parent, out.name)
    records = [own] if own.exists() else sorted(out.glob(f"*{SWEEP_RECORD}"))
    if not records:
        raise ValueError(f"{out}: no sweep here (expected {out}/<sweep>{SWEEP_RECORD}, written by mcrr sweep)")
    rows = []
    for path in records:
        try:
            record = json.loads(path.read_text())
            trials = record["trials"]
        except (OSError, ValueError, KeyError, TypeError):
            raise ValueError(f"{path}: not a sweep record (expected JSON written by mcrr sweep)") from None
        for name, trial in trials.items():
            rows.append({"sweep": record["name"], **trial_status(path.parent / record["name"] / name, trial["budget"])})
    return rows


def status_table(rows: list[dict]) -> str:
    lines = [f"{'sweep':<16} {'trial':<24} {'env steps / budget':>24}  {'last eval':>20}  state"]
    for r in rows:
        steps = f"{r['env_steps']:,} / {r['budget']:,}"
        last = "-" if r["mean_win_rate"] is None else f"{r['mean_win_rate']:.3f} @ {r['eval_env_steps']:,}"
        lines.append(f"{r['sweep']:<16} {r['trial']:<24} {steps:>24}  {last:>20}  {r['state']}")
    return "\n".join(lines) + "\n"
