"""The Ray driver of `mcrr sweep`: one Ray task (num_cpus=1) per trial that is short of its
budget, each calling trial.run_trial in a worker process. Ray is imported only here, when a
sweep runs.

A task whose worker process dies (killed, out of memory, its node lost) is retried up to
`max_retries` times; the retry resumes the trial from its own resume state. A trial that raises
is not retried (the same error would come again): its error is in its folder (sweep-failed.txt)
and the others go on. Running the same command again continues the sweep: finished trials are
skipped, paused or killed ones resume.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..atomic_io import write_text_atomic
from ..learn.config import load_config
from .status import record_path
from .sweep_file import Sweep
from .trial import resume_env_steps, trial_budget

MAX_RETRIES = 3


def import_ray():
    try:
        import ray
    except ImportError:
        raise SystemExit("mcrr sweep: Ray is not installed; install it with pip install -e '.[sweep]'") from None
    return ray


def plan(sweep: Sweep, out: str | Path) -> list[dict]:
    """Each trial's config overrides, folder and budget; every trial config is checked here,
    before any task starts."""
    rows = []
    for trial in sweep.trials:
        overrides = trial.overrides(sweep.name)
        try:
            cfg = load_config(sweep.config, overrides)
        except ValueError as e:
            raise ValueError(f"{sweep.path}: trial {trial.name}: {e}") from None
        rows.append(
            {
                "trial": trial.name,
                "overrides": overrides,
                "dir": sweep.trial_dir(out, trial),
                "budget": trial_budget(sweep.until, cfg.run.total_env_steps),
            }
        )
    return rows


def write_record(sweep: Sweep, out: Path, rows: list[dict]) -> None:
    (Path(out) / sweep.name).mkdir(parents=True, exist_ok=True)
    record = {
        "name": sweep.name,
        "sweep_file": str(sweep.path),
        "config": str(sweep.config),
        "until": sweep.until,
        "trials": {r["trial"]: {"budget": r["budget"], "overrides": r["overrides"]} for r in rows},
    }
    write_text_atomic(record_path(out, sweep.name), json.dumps(record, indent=1) + "\n")


def join_cluster(ray, address: str) -> None:
    """ray.init on an existing cluster. A cluster made by `ray start` (Ray >= 2.59) checks a
    token on every request, but a client joining by address sends none unless RAY_AUTH_MODE
    says token: so token is the default here (RAY_AUTH_MODE=disabled for a cluster without
    authentication); the token comes from RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or
    ~/.ray/auth_token, as Ray reads it. Ray reads the mode when it is imported: run_sweep
    sets it before importing Ray."""
    try:
        ray.init(address=address, runtime_env={"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}})
    except ConnectionError as e:
        mode = os.environ["RAY_AUTH_MODE"]
        hint = (
            "the cluster's token must be in RAY_AUTH_TOKEN or ~/.ray/auth_token (`ray get-auth-token` on the head), "
            "or set RAY_AUTH_MODE=disabled for a cluster without authentication"
            if mode == "token"
            else "set RAY_AUTH_MODE=token (and the cluster's token) for a cluster with authentication"
        )
        raise SystemExit(f"mcrr sweep: cannot join the Ray cluster at {address} (RAY_AUTH_MODE={mode}): {hint}") from e


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    address: str | None = None,
    max_concurrent: int | None = None,
    max_retries: int = MAX_RETRIES,
    log=print,
) -> list[dict]:
    """Run every trial short of its budget to it; one result per trial ({"trial", "env_steps",
    "budget", "action"} or {"trial", "error"}). Uses the running Ray when this process has
    one, else joins `address`, else starts a local Ray with max_concurrent (default: this
    machine's cores) CPUs; at most max_concurrent trials are in flight at once."""
    out = Path(out).resolve()
    rows = plan(sweep, out)
    write_record(sweep, out, rows)
    todo = []
    results = []
    for r in rows:
        steps = resume_env_steps(r["dir"])
        if steps is not None and steps >= r["budget"]:
            results.append({"trial": r["trial"], "env_steps": steps, "budget": r["budget"], "action": "skipped"})
        else:
            todo.append(r)
    log(
        f"sweep {sweep.name}: {len(rows)} trials, {len(rows) - len(todo)} at their budget of "
        f"{sweep.until:,} env steps, {len(todo)} to run -> {out / sweep.name}"
    )
    if not todo:
        return results
    if address:
        os.environ.setdefault("RAY_AUTH_MODE", "token")  # before Ray is imported: join_cluster
    ray = import_ray()
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            join_cluster(ray, address)
        else:
            ray.init(
                num_cpus=max_concurrent or os.cpu_count(),
                include_dashboard=False,
                runtime_env={"env_vars": {"PYTHONPATH": _pythonpath()}},
            )
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_ray_trial)
        waiting = list(todo)  # at most max_concurrent in flight (on a cluster too)
        refs, pending = {}, []

        def submit():
            while waiting and (max_concurrent is None or len(pending) < max_concurrent):
                r = waiting.pop(0)
                ref = task.remote(str(sweep.config), r["overrides"], str(r["dir"]), sweep.until)
                refs[ref] = r
                pending.append(ref)

        submit()
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            r = refs[ready[0]]
            try:
                result = ray.get(ready[0])
                log(f"{r['trial']}: {result['action']}, {result['env_steps']:,} / {r['budget']:,} env steps")
            except Exception as e:  # the trial raised, or its worker died more than max_retries times
                result = {"trial": r["trial"], "error": _one_line(e)}
                log(f"{r['trial']}: failed: {result['error']}")
            results.append(result)
            submit()
    finally:
        if started_here:
            ray.shutdown()
    order = {r["trial"]: i for i, r in enumerate(rows)}
    return sorted(results, key=lambda res: order[res["trial"]])


def _ray_trial(config_path: str, overrides: list[str], run_dir: str, until: int) -> dict:
    from .trial import run_trial

    return run_trial(
        config_path,
        overrides,
        run_dir,
        until,
        threads=1,
        log=lambda line: print(f"[{Path(run_dir).name}] {line}", flush=True),
    )


def _pythonpath() -> str:
    """This process's import path for local workers: they import the same mcrr_core."""
    root = str(Path(__file__).resolve().parents[2])
    parts = [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
    return os.pathsep.join(parts)


def _one_line(e: BaseException) -> str:
    cause = getattr(e, "cause", None)  # ray.exceptions.RayTaskError wraps the trial's exception
    text = str(cause if cause is not None else e).strip().splitlines()
    return text[-1] if text else type(e).__name__
