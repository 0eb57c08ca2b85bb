"""`mcrr sweep`: the sweep file's trials and names (pure), a smoke sweep on a local Ray with 2
CPUs that `mcrr report` reads, and a trial whose Ray worker is killed mid-run: retried, it
resumes from its own resume state and logs no env step twice."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from mcrr_core.sweep.sweep_file import load_sweep, parse_sweep, toml_value, trial_name

REPO = Path(__file__).resolve().parents[1]

# every trial a few hundred env steps: small batches, short evaluations, the task-representation
# stage shortened and shared through its cache
TINY = {
    "train.envs_per_task": 2,
    "train.episodes_per_iteration": 2,
    "train.batch_episodes": 2,
    "train.eval_episodes": 2,
    "train.eval_interval_steps": 100,
    "train.save_interval_steps": 100,
    "task_rep.explore_steps": 100,
    "task_rep.explainer_iterations": 2,
    "task_rep.transfer_steps": 100,
    "task_rep.transfer_iterations": 2,
}


def write_sweep(path: Path, name: str, until: int, variants, seeds, cache: Path, extra: dict | None = None) -> Path:
    fixed = dict(TINY, **{"task_rep.cache_dir": str(cache)}, **(extra or {}))
    lines = [f'name = "{name}"', 'config = "configs/smoke.toml"', f"until = {until}", "[set]"]
    lines += [f'"{k}" = {toml_value(v)}' for k, v in fixed.items()]
    lines += ["[grid]", f"variant = {toml_value(list(variants))}", f"seed = {toml_value(list(seeds))}"]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------- the sweep file (no Ray)
def test_trials_are_the_product_with_deterministic_names():
    raw = {
        "name": "lr",
        "config": "configs/smoke.toml",
        "until": 500,
        "set": {"train.eval_episodes": 4},
        "grid": {"variant": ["mcrr", "mattar"], "seed": [0, 2], "set": {"train.lr": [5e-4, 0.001]}},
    }
    sweep = parse_sweep(raw, REPO / "examples/sweeps/x.toml")
    assert sweep.config == (REPO / "configs/smoke.toml").resolve()  # not beside the sweep file: the repo's
    names = [t.name for t in sweep.trials]
    assert len(names) == 2 * 2 * 2 == len(set(names))
    assert names[:3] == ["mcrr-s0-lr0.0005", "mcrr-s0-lr0.001", "mcrr-s2-lr0.0005"]
    assert names == [t.name for t in parse_sweep(raw, REPO / "examples/sweeps/x.toml").trials]
    trial = sweep.trials[-1]
    assert trial.name == trial_name("mattar", 2, [("train.lr", 0.001)]) == "mattar-s2-lr0.001"
    assert trial.overrides("lr") == [
        "train.eval_episodes=4",
        'run.variant="mattar"',
        "run.seed=2",
        'run.name="lr-mattar-s2-lr0.001"',
        "train.lr=0.001",
    ]
    from mcrr_core.learn.config import load_config

    cfg = load_config(sweep.config, trial.overrides("lr"))  # the same mechanism as mcrr train --set
    assert (cfg.run.variant, cfg.run.seed, cfg.train.lr, cfg.train.eval_episodes) == ("mattar", 2, 0.001, 4)


def test_shipped_sweeps():
    m = load_sweep(REPO / "examples/sweeps/M-comparison.toml")
    assert m.until == 2_500_000 and m.config.name == "M-collisions.toml"
    assert [t.name for t in m.trials] == [f"{v}-s{s}" for v in ("mcrr", "no_role", "mattar") for s in (0, 1, 2)]
    smoke = load_sweep(REPO / "examples/sweeps/smoke.toml")
    assert len(smoke.trials) == 4
    for series in ("SZ", "MMM"):
        s = load_sweep(REPO / f"examples/sweeps/{series}.toml")
        assert s.config.name == f"{series}-collisions.toml" and [t.name for t in s.trials] == ["mcrr-s0", "mcrr-s1"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"grid": {"variant": ["mcr"]}}, "grid.variant: expected one of"),
        ({"grid": {"seed": [0, 0]}}, "grid.seed: a value appears twice"),
        ({"grid": {"seed": ["0"]}}, "grid.seed: expected a list of int"),
        ({"grid": {"set": {"run.seed": [1]}}}, "set by the sweep itself"),
        ({"grid": {"set": {"lr": [1]}}}, "expected SECTION.FIELD=VALUE"),
        ({"grid": {"lrs": [1]}}, "grid.lrs: unknown"),
        ({"until": 0}, "until: expected a number of env steps"),
        ({"name": "a/b"}, "name: expected a folder name"),
        ({"config": "configs/nope.toml"}, "config: 'configs/nope.toml' not found"),
        ({"budget": 3}, "unknown key 'budget'"),
    ],
)
def test_bad_sweep_files_name_the_field(change, message):
    raw = dict({"name": "s", "config": "configs/smoke.toml", "until": 10, "grid": {"seed": [0]}}, **change)
    with pytest.raises(ValueError, match=message) as info:
        parse_sweep(raw, "sw.toml")
    assert str(info.value).startswith("sw.toml: ") and "\n" not in str(info.value)


def test_sweep_without_ray_names_the_extra(monkeypatch):
    import sys

    from mcrr_core.sweep.ray_runner import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(SystemExit, match=r"pip install -e '\.\[sweep\]'"):
        import_ray()


def test_status_of_trials_not_started_and_failed(tmp_path, capsys):
    from mcrr_core.cli import main
    from mcrr_core.sweep.trial import FAILED

    record = {"name": "s", "until": 500, "trials": {"mcrr-s0": {"budget": 500}, "mcrr-s1": {"budget": 400}}}
    (tmp_path / "s.sweep.json").write_text(json.dumps(record))
    (tmp_path / "s" / "mcrr-s1").mkdir(parents=True)
    (tmp_path / "s" / "mcrr-s1" / FAILED).write_text("ValueError: planted\n")
    assert main(["sweep", "--status", str(tmp_path / "s")]) == 0
    lines = capsys.readouterr().out.splitlines()[1:]
    assert lines[0].split()[1:] == ["mcrr-s0", "0", "/", "500", "-", "not", "started"]
    assert lines[1].split()[1:] == ["mcrr-s1", "0", "/", "400", "-", "failed:", "ValueError:", "planted"]
    assert main(["sweep", "--status", str(tmp_path / "s" / "mcrr-s0")]) == 2  # not a sweep folder


def test_a_trial_resumes_only_its_own_config():
    from mcrr_core.learn.config import load_config
    from mcrr_core.sweep.trial import config_difference

    base = load_config(REPO / "configs/smoke.toml").to_dict()
    assert config_difference(base, load_config(REPO / "configs/smoke.toml", ["run.threads=3"]).to_dict()) is None
    other = load_config(REPO / "configs/smoke.toml", ["train.lr=0.123"]).to_dict()
    assert config_difference(base, other).startswith("train.lr = ")


# ---------------------------------------------------------------- on Ray
try:
    import ray
except ImportError:
    ray = None
needs_ray = pytest.mark.skipif(ray is None, reason="Ray is not installed (pip install -e '.[sweep]')")


@pytest.fixture(scope="module")
def local_ray():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        configure_logging=False,
        runtime_env={"env_vars": {"PYTHONPATH": str(REPO)}},
    )
    yield ray
    ray.shutdown()


def metric_steps(run_dir: Path) -> list[int]:
    from mcrr_core.metrics_log import read_metrics

    return [r["env_steps"] for r in read_metrics(run_dir)]


@needs_ray
def test_smoke_sweep_completes_continues_and_reports(local_ray, tmp_path, capsys):
    from mcrr_core.cli import main
    from mcrr_core.report import evaluate_runs
    from mcrr_core.sweep.ray_runner import run_sweep
    from mcrr_core.sweep.status import sweep_status

    sweep = load_sweep(
        write_sweep(tmp_path / "smoke.toml", "smoke", 200, ["mcrr", "no_role"], [0, 1], tmp_path / "task-rep-cache")
    )
    out = tmp_path / "runs"
    results = run_sweep(sweep, out, max_concurrent=2)  # two trials in flight, then the next two
    assert [r["trial"] for r in results] == ["mcrr-s0", "mcrr-s1", "no_role-s0", "no_role-s1"]
    assert all(r.get("action") == "started" and r["env_steps"] >= 200 for r in results), results
    dirs = sorted((out / "smoke").glob("*"))  # what `mcrr report runs/smoke/*` reads
    assert [d.name for d in dirs] == ["mcrr-s0", "mcrr-s1", "no_role-s0", "no_role-s1"]
    for d in dirs:
        steps = metric_steps(d)
        assert steps == sorted(set(steps)) and steps[-1] >= 200
        run = json.loads((d / "model" / "config.json").read_text())["train_config"]["run"]
        variant, seed = d.name.split("-s")
        assert (run["variant"], run["seed"], run["name"], run["threads"]) == (variant, int(seed), f"smoke-{d.name}", 1)
        assert run["total_env_steps"] == 6000  # the config's own total; the sweep's budget paused it
    # the same sweep again: every trial is at its budget and skipped
    assert [r["action"] for r in run_sweep(sweep, out)] == ["skipped"] * 4
    rows = sweep_status(out)
    assert [(r["trial"], r["state"]) for r in rows] == [(d.name, "done") for d in dirs]
    assert all(r["mean_win_rate"] is not None and 0 <= r["mean_win_rate"] <= 1 for r in rows)
    assert main(["sweep", "--status", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "mcrr-s1" in printed and "/ 200" in printed and "done" in printed
    # mcrr report reads the trial folders
    report = evaluate_runs(
        [str(d) for d in dirs], episodes=2, seeds=(0,), cache_path=tmp_path / "cache.json", log=lambda line: None
    )
    assert {r["variant"] for r in report} == {"mcrr", "no_role"}
    assert {r["training_seed"] for r in report} == {0, 1}
    assert all(r["win_rate"] is not None for r in report if r["kind"] == "source")


@needs_ray
def test_killed_trial_is_retried_and_resumes_without_logging_a_step_twice(local_ray, tmp_path):
    from mcrr_core.learn.run_folder import LOCK
    from mcrr_core.sweep.ray_runner import run_sweep
    from mcrr_core.sweep.status import lock_held, sweep_status
    from mcrr_core.sweep.trial import resume_env_steps

    sweep = load_sweep(write_sweep(tmp_path / "kill.toml", "kill", 700, ["mcrr"], [0], tmp_path / "task-rep-cache"))
    out = tmp_path / "runs"
    trial_dir = out / "kill" / "mcrr-s0"
    results: list = []
    driver = threading.Thread(target=lambda: results.extend(run_sweep(sweep, out)))
    driver.start()
    # wait for a resume state part-way through the budget, then SIGKILL the worker holding the lock
    deadline = time.monotonic() + 300
    while not ((resume_env_steps(trial_dir) or 0) > 0 and lock_held(trial_dir)):
        assert driver.is_alive() and time.monotonic() < deadline, "the trial never saved a resume state"
        time.sleep(0.2)
    assert [r["state"] for r in sweep_status(out)] == ["running"]  # run.lock held by the worker
    killed_pid = int((trial_dir / LOCK).read_text().split()[0])
    assert killed_pid != os.getpid()
    steps_at_kill = resume_env_steps(trial_dir)
    assert steps_at_kill < 700  # killed part-way through its budget
    os.kill(killed_pid, signal.SIGKILL)
    driver.join(timeout=400)
    assert not driver.is_alive()
    assert len(results) == 1 and results[0].get("action") == "resumed", results
    assert results[0]["env_steps"] >= 700
    steps = metric_steps(trial_dir)
    assert steps == sorted(set(steps)), f"a step logged twice: {steps}"
    history = json.loads((trial_dir / "model" / "provenance.json").read_text())["history"]
    assert len(history) >= 2  # the killed process, then the retry
    assert history[-1]["from_env_steps"] >= steps_at_kill > 0  # the retry went on from the saved state
    assert f"pid {killed_pid}" in " ".join(history[0]["command"])
    assert int((trial_dir / LOCK).read_text().split()[0]) != killed_pid


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop_cluster(temp_dir: str) -> None:
    """Kill the processes of the cluster under temp_dir only (`ray stop` would stop every Ray
    on the machine, a sweep in the background included)."""
    import subprocess

    subprocess.run(["pkill", "-9", "-f", temp_dir], check=False)


@needs_ray
def test_address_joins_a_cluster_started_with_ray_start(tmp_path):
    """`mcrr sweep --address` on a cluster made by `ray start --head` (token authentication on,
    as Ray >= 2.59 does): the trial runs there, and RAY_AUTH_MODE=disabled gives a one-line
    error naming the address and the mode."""
    import subprocess
    import sys
    import tempfile

    ray_cli = str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="ray-join-", dir="/tmp")  # short: Ray's socket paths are limited
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    env.update(PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0")
    start = [ray_cli, "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false"]
    start += ["--node-ip-address=127.0.0.1", f"--temp-dir={temp_dir}", "--disable-usage-stats"]
    subprocess.run(start, env=env, check=True, capture_output=True, timeout=120)
    try:
        sweep = write_sweep(tmp_path / "join.toml", "join", 100, ["no_role"], [0], tmp_path / "task-rep-cache")
        cmd = [sys.executable, "-m", "mcrr_core.cli", "sweep", str(sweep), "--address", f"127.0.0.1:{port}"]
        cmd += ["--out", str(tmp_path / "runs")]
        refused = subprocess.run(
            cmd, env=dict(env, RAY_AUTH_MODE="disabled"), capture_output=True, text=True, timeout=300
        )
        assert refused.returncode != 0
        assert f"cannot join the Ray cluster at 127.0.0.1:{port} (RAY_AUTH_MODE=disabled)" in refused.stderr
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        steps = metric_steps(tmp_path / "runs" / "join" / "no_role-s0")
        assert steps and steps[-1] >= 100 and steps == sorted(set(steps))
    finally:
        _stop_cluster(temp_dir)
