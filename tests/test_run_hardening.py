"""Runs, loading and the command line under bad input and faults: one writer per run folder,
no metric step logged twice, strict checkpoint loading (dtypes, finite values, model sizes,
resume fields), saves through symlinks, user maps that may not shadow built-in ones, a report
cache that sees a refitted task, validated command-line numbers and standard JSON output.
Every fixture is made here by code: tiny runs and untrained checkpoints in a tmp folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from mcrr_core import atomic_io
from mcrr_core import checkpoint as ckpt
from mcrr_core.cli import main
from mcrr_core.learn.config import config_from_dict
from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.trainer import Trainer
from mcrr_core.learn.transfer import save_fitted_task_reps

REPO = Path(__file__).resolve().parent.parent

TINY = {
    "run": {
        "name": "t",
        "variant": "qmix",
        "source_tasks": ["3m"],
        "series": "M",
        "seed": 3,
        "total_env_steps": 300,
        "threads": 1,
    },
    "model": {"hidden": 16, "heads": 2, "role_dim": 8, "task_dim": 4, "mixer_embed": 8},
    "train": {
        "envs_per_task": 4,
        "episodes_per_iteration": 4,
        "batch_episodes": 4,
        "buffer_episodes": 64,
        "eps_anneal_steps": 1000,
        "role_interval": 2,
        "target_update_episodes": 20,
        "eval_interval_steps": 100,
        "eval_episodes": 4,
        "save_interval_steps": 100_000,
    },
}


def toml_text(tables: dict) -> str:
    lines = []
    for section, fields in tables.items():
        lines.append(f"[{section}]")
        lines += [f"{key} = {json.dumps(value)}" for key, value in fields.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def config_file(tmp_path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(toml_text(TINY))
    return path


def quiet(*_):
    pass


def run_python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter with this repository importable (a second process)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def steps_logged(run_dir: Path) -> list[int]:
    return [r["env_steps"] for r in atomic_io.read_jsonl(run_dir / "metrics.jsonl")]


def rewrite_checkpoint(path: Path, **changes) -> None:
    """Save the checkpoint at ``path`` again with some of its parts replaced."""
    c = ckpt.load_checkpoint(path)
    parts = dict(
        config=c.config,
        weights=c.weights,
        task_reps=c.task_reps,
        train_state=c.train_state,
        optimizer_state=c.optimizer_state,
        provenance=c.provenance,
        extra_tensors=c.extra_tensors or None,
    )
    parts.update(changes)
    ckpt.save_checkpoint(path, **parts)


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    return err


# ------------------------------------------------------------------------------ runs
def test_a_run_killed_before_its_first_resume_state_is_not_logged_twice(tmp_path, config_file, capsys):
    """kill -9 after the evaluations were logged but before resume/ exists; the same command
    then refuses (naming --restart) instead of logging every step again after the old ones."""
    out = tmp_path / "run"
    killed = run_python(
        f"""
        import os, signal
        from mcrr_core.learn.trainer import Trainer
        Trainer.save_resume = lambda self: os.kill(os.getpid(), signal.SIGKILL)
        from mcrr_core.cli import main
        main(["train", "--config", {str(config_file)!r}, "--out", {str(out)!r}])
        """,
        tmp_path,
    )
    assert killed.returncode == -9
    first = steps_logged(out)
    assert first and not (out / "resume").exists()
    assert main(["train", "--config", str(config_file), "--out", str(out)]) == 2
    assert "--restart" in one_line_error(capsys)
    assert steps_logged(out) == first
    assert main(["train", "--config", str(config_file), "--out", str(out), "--restart"]) == 0
    steps = steps_logged(out)
    assert steps == sorted(set(steps)) and steps[-1] >= 300


def test_metrics_refuse_a_step_that_is_already_logged(tmp_path):
    from mcrr_core.learn.run_folder import RunFolder, RunFolderError

    folder = RunFolder(tmp_path)
    folder.append_metrics({"env_steps": 100})
    with pytest.raises(RunFolderError, match="step 100 is already logged"):
        RunFolder(tmp_path).append_metrics({"env_steps": 100})
    assert steps_logged(tmp_path) == [100]


def test_a_second_trainer_on_a_run_folder_exits_at_once_naming_the_holder(tmp_path):
    out = tmp_path / "run"
    Trainer(config_from_dict(TINY), out, log=quiet).train(stop_after_iterations=1)
    before = (out / "metrics.jsonl").read_bytes()
    holder = Trainer.resume(out, log=quiet)  # this process now trains into out
    try:
        second = run_python(
            f"""
            import sys
            from mcrr_core.cli import main
            sys.exit(main(["train", "--resume", "--out", {str(out)!r}]))
            """,
            tmp_path,
        )
    finally:
        getattr(holder, "run_folder", None) and holder.run_folder.unlock()
    assert second.returncode == 2, second.stdout + second.stderr
    assert f"pid {os.getpid()}" in second.stderr and second.stderr.strip().count("\n") == 0
    assert (out / "metrics.jsonl").read_bytes() == before


def test_train_into_a_folder_below_a_file_fails_before_any_work(tmp_path, config_file, capsys, monkeypatch):
    import mcrr_core.learn.trainer as trainer_module

    def no_stage(*_a, **_k):
        raise AssertionError("the task-representation stage ran before the output folder was checked")

    monkeypatch.setattr(trainer_module, "train_task_representations", no_stage)
    (tmp_path / "X").write_text("a file")
    config_file.write_text(toml_text(dict(TINY, run=dict(TINY["run"], variant="mattar", source_tasks=["3m", "4m"]))))
    assert main(["train", "--config", str(config_file), "--out", str(tmp_path / "X" / "sub")]) == 2
    assert "is a file" in one_line_error(capsys)


# ------------------------------------------------------------------------------ loading
@pytest.fixture
def untrained(tmp_path) -> Path:
    return save_untrained_checkpoint(
        tmp_path / "u", variant="qmix", source_tasks=("3m",), hidden=16, heads=2, role_dim=8, mixer_embed=8
    )


@pytest.mark.parametrize("damage", ["int32", "bool", "nan", "1e38"])
def test_weights_of_a_wrong_dtype_or_not_finite_are_refused_naming_the_tensor(untrained, capsys, damage):
    c = ckpt.load_checkpoint(untrained)
    key = next(k for k in c.weights if k.endswith("weight"))
    change = {
        "int32": lambda t: t.to(torch.int32),
        "bool": lambda t: t > 0,
        "nan": lambda t: t.clone().fill_(float("nan")),
        "1e38": lambda t: t.clone().fill_(1e38),
    }[damage]
    rewrite_checkpoint(untrained, weights=dict(c.weights, **{key: change(c.weights[key])}))
    assert main(["evaluate", str(untrained), "--task", "3m", "--episodes", "2", "--json"]) == 2
    err = one_line_error(capsys)
    assert "weights.safetensors" in err and key.removeprefix("model.") in err


def test_evaluate_json_is_standard_json_with_null_for_a_value_that_is_not_a_number(untrained, capsys, monkeypatch):
    import mcrr_core.learn.evaluation as evaluation

    real = evaluation.evaluate_checkpoint

    def with_nan(*args, **kwargs):
        return dict(real(*args, **kwargs), q_tot_start=float("nan"))

    monkeypatch.setattr(evaluation, "evaluate_checkpoint", with_nan)
    assert main(["evaluate", str(untrained), "--task", "3m", "--episodes", "2", "--json"]) == 0

    def refuse(token):
        raise ValueError(f"not standard JSON: {token}")

    result = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert result["q_tot_start"] is None and 0.0 <= result["win_rate"] <= 1.0


@pytest.mark.parametrize(
    "model,field", [({"hidden": -64}, "model.hidden"), ({"hidden": 0}, "model.hidden"), ({"heads": 3}, "model.heads")]
)
def test_model_sizes_are_range_checked_when_a_config_is_read(untrained, capsys, model, field):
    c = ckpt.load_checkpoint(untrained)
    train_config = dict(c.config["train_config"], model=dict(c.config["train_config"]["model"], **model))
    rewrite_checkpoint(untrained, config=dict(c.config, train_config=train_config))
    with pytest.raises(ckpt.CheckpointError, match=field) as err:
        load_trained(untrained)
    assert "config.json" in str(err.value)
    for command in (
        ["evaluate", str(untrained), "--task", "3m"],
        ["replay", str(untrained), "--task", "3m"],
        ["transfer", str(untrained), "--task", "4m"],
        ["report", str(untrained), "--cache", ""],
    ):
        assert main(command) == 2
        assert field in one_line_error(capsys)


@pytest.mark.parametrize(
    "damage,field",
    [("buffers_saved", "buffers_saved"), ("train_config", "train_config"), ("task_env_steps", "task_env_steps")],
)
def test_a_damaged_resume_state_is_one_line_naming_file_and_field(tmp_path, damage, field):
    out = tmp_path / "run"
    Trainer(
        config_from_dict(
            dict(
                TINY,
                run=dict(TINY["run"], variant="mattar", source_tasks=["3m", "4m"]),
                task_rep={"explore_steps": 100, "explainer_iterations": 2, "explainer_batch": 16},
            )
        ),
        out,
        log=quiet,
    ).train(stop_after_iterations=1)
    c = ckpt.load_checkpoint(out / "resume")
    if damage == "train_config":
        rewrite_checkpoint(out / "resume", config={k: v for k, v in c.config.items() if k != "train_config"})
        file = "config.json"
    else:
        ts = dict(c.train_state)
        if damage == "buffers_saved":
            del ts["buffers_saved"]
        else:
            ts["task_env_steps"] = ts["task_env_steps"][:1]
        rewrite_checkpoint(out / "resume", train_state=ts)
        file = "train_state.json"
    with pytest.raises(ckpt.CheckpointError) as err:
        Trainer.resume(out, log=quiet)
    message = str(err.value)
    assert file in message and field in message and "\n" not in message


def fitted(z: list[float]) -> dict:
    """What `mcrr transfer` stores for an unseen task 4m of a one-source (3m) checkpoint."""
    return {"4m": {"z": z, "weights": {"3m": 1.0}, "kind": "fitted"}}


def test_transfer_through_a_symlink_updates_its_target_and_leaves_the_link(tmp_path, capsys):
    real = save_untrained_checkpoint(
        tmp_path / "real",
        variant="mcrr",
        source_tasks=("3m",),
        hidden=16,
        heads=2,
        role_dim=8,
        mixer_embed=8,
        task_dim=4,
    )
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    save_fitted_task_reps(load_trained(link), fitted([0.0, 1.0, 0.0, 0.0]))  # as `mcrr transfer LINK` stores
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert load_trained(real).checkpoint.task_reps["4m"]["kind"] == "fitted"
    assert not list(tmp_path.glob("*.tmp-*")) and not list(real.parent.glob("*.tmp-*"))
    assert main(["transfer", str(link), "--task", "5m"]) == 0  # the command, one source task: w = 1
    assert link.is_symlink() and set(load_trained(real).checkpoint.task_reps) == {"3m", "4m", "5m"}


def test_a_transfer_killed_while_saving_is_cleaned_up_by_the_next(tmp_path):
    """kill -9 in the middle of writing the checkpoint's new files: the previous checkpoint is
    intact, and the next save removes the half-written temporary directory."""
    real = save_untrained_checkpoint(
        tmp_path / "run",
        variant="mcrr",
        source_tasks=("3m",),
        hidden=16,
        heads=2,
        role_dim=8,
        mixer_embed=8,
        task_dim=4,
    )
    killed = run_python(
        f"""
        import os, signal
        from mcrr_core import atomic_io
        from mcrr_core.learn.loading import load_trained
        from mcrr_core.learn.transfer import save_fitted_task_reps
        write = atomic_io.write_new_file
        def write_then_die(path, data):
            write(path, data)
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_io.write_new_file = write_then_die
        save_fitted_task_reps(load_trained({str(real)!r}), {fitted([0.0, 1.0, 0.0, 0.0])!r})
        """,
        tmp_path,
    )
    assert killed.returncode == -9
    assert list(real.parent.glob("model.tmp-*")) and "4m" not in load_trained(real).checkpoint.task_reps
    save_fitted_task_reps(load_trained(real), fitted([0.0, 0.0, 1.0, 0.0]))
    assert not list(real.parent.glob("*.tmp-*"))
    assert load_trained(real).checkpoint.task_reps["4m"]["z"] == [0.0, 0.0, 1.0, 0.0]


def test_a_killed_file_write_leaves_a_temporary_that_the_next_write_removes(tmp_path):
    target = tmp_path / "eval-cache.json"
    atomic_io.write_json_atomic(target, {"a": 1})
    leftover = tmp_path / ("eval-cache.json" + atomic_io.TMP_MARK + "killed")
    leftover.write_text('{"a": ')  # what a writer killed mid-write leaves
    old = time.time() - 86_400  # a day old: its writer is long gone
    os.utime(leftover, (old, old))
    atomic_io.write_json_atomic(target, {"a": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval-cache.json"]


# ------------------------------------------------------------------------------ maps and the report
def test_a_user_map_may_not_take_a_built_in_name_unless_it_says_so(tmp_path, monkeypatch):
    from mcrr_core.env.maps import MapError, get_map

    maps = tmp_path / "maps"
    maps.mkdir()
    user = maps / "mine.toml"
    user.write_text('series = "M"\n[maps.3m]\nallies = { marine = 1 }\nenemies = { zealot = 5 }\nlimit = 60\n')
    monkeypatch.setenv("MCRR_MAP_PATH", str(maps))
    with pytest.raises(MapError, match="replaces_builtin") as err:
        get_map("3m")
    assert str(user) in str(err.value) and "3m" in str(err.value)
    user.write_text(
        'series = "M"\nreplaces_builtin = ["3m"]\n'
        "[maps.3m]\nallies = { marine = 1 }\nenemies = { zealot = 5 }\nlimit = 61\n"
    )
    monkeypatch.setenv("MCRR_MAP_PATH", str(maps) + os.pathsep)  # another key: the registry is read again
    assert get_map("3m").limit == 61 and get_map("3m").enemies == (("zealot", 5),)


def test_the_report_evaluates_a_task_again_after_transfer_refits_it(tmp_path):
    from mcrr_core.report import evaluate_runs

    path = save_untrained_checkpoint(
        tmp_path / "run",
        variant="mcrr",
        source_tasks=("3m",),
        hidden=16,
        heads=2,
        role_dim=8,
        mixer_embed=8,
        task_dim=4,
    )
    cache = tmp_path / "cache.json"

    def fit(z):
        save_fitted_task_reps(load_trained(path), fitted(z))

    def evaluated():
        lines = []
        evaluate_runs([path], episodes=2, seeds=(0,), cache_path=cache, log=lines.append)
        return [line.split(" on ")[1].split(" ")[0] for line in lines]

    fit([1.0, 0.0, 0.0, 0.0])
    assert evaluated() == ["3m", "4m"]
    assert evaluated() == []  # the same evaluations: all from the cache
    fit([0.0, 1.0, 0.0, 0.0])  # transfer refits 4m: another representation
    assert evaluated() == ["4m"]


# ------------------------------------------------------------------------------ command line
@pytest.mark.parametrize("argument", [["--episodes", "0"], ["--episodes", "-2"], ["--epsilon", "5"]])
def test_replay_numbers_are_validated(untrained, tmp_path, capsys, argument):
    with pytest.raises(SystemExit) as exit_info:
        main(["replay", str(untrained), "--task", "3m", "--out", str(tmp_path / "trace"), *argument])
    assert exit_info.value.code == 2
    assert argument[0] in capsys.readouterr().err
    assert not (tmp_path / "trace").exists()
