"""`--device auto|cpu|cuda[:N]`: the string is validated, resolved against what the machine has
(a missing CUDA is one clear line), and naming the CPU computes exactly what naming no device
does: the same weights bit for bit after training, the same evaluation, the same replay, the
same fitted task representation. (The GPU path itself runs in tools/gpu_check.sh.)"""

import json
import shutil

import numpy as np
import pytest
import torch

from mcrr_core import checkpoint as ckpt
from mcrr_core.cli import main
from mcrr_core.learn.device import DeviceError, module_device, parse_device, resolve_device
from mcrr_core.learn.evaluation import evaluate_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.trainer import Trainer

CPU = torch.device("cpu")

# configs/smoke.toml made tiny: a few hundred env steps of every stage (MATTAR explainer,
# collection, TD and contrastive updates, evaluation, checkpoints)
TINY = [
    "model.hidden=16",
    "model.heads=2",
    "model.role_dim=8",
    "model.task_dim=4",
    "model.mixer_embed=8",
    "train.envs_per_task=4",
    "train.episodes_per_iteration=4",
    "train.batch_episodes=4",
    "train.eval_interval_steps=200",
    "train.eval_episodes=4",
    "train.save_interval_steps=100000",
    "task_rep.explore_steps=200",
    "task_rep.explainer_iterations=3",
    "task_rep.explainer_batch=32",
    "run.threads=1",
]


@pytest.fixture
def no_cuda(monkeypatch):
    """This machine as one without CUDA, whatever it has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


@pytest.mark.parametrize(
    "text,parsed",
    [
        ("auto", "auto"),
        ("cpu", "cpu"),
        ("CPU", "cpu"),
        ("cuda", "cuda"),
        ("cuda:0", "cuda:0"),
        (" cuda:12 ", "cuda:12"),
    ],
)
def test_device_strings_are_parsed(text, parsed):
    assert parse_device(text) == parsed


@pytest.mark.parametrize("text", ["", "gpu", "cuda:", "cuda:x", "cuda:-1", "cpu:0", "mps", "cuda0", "auto:1"])
def test_bad_device_strings_are_refused_in_one_line(text):
    with pytest.raises(DeviceError) as e:
        parse_device(text)
    assert "\n" not in str(e.value) and "expected auto, cpu, cuda or cuda:N" in str(e.value)


def test_auto_is_the_cpu_without_cuda_and_cuda_without_it_is_one_clear_line(no_cuda):
    assert resolve_device("auto") == CPU
    assert resolve_device("cpu") == CPU
    assert resolve_device(None) == CPU
    for text in ("cuda", "cuda:1"):
        with pytest.raises(DeviceError, match=rf"^--device {text}: CUDA is not available on this machine") as e:
            resolve_device(text)
        assert "\n" not in str(e.value)


def test_the_cli_refuses_cuda_without_it_and_bad_strings(no_cuda, tmp_path, capsys, untrained_3m):
    assert main(["evaluate", str(untrained_3m), "--task", "3m", "--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mcrr: error: --device cuda: CUDA is not available") and "\n" not in err
    assert main(["train", "--config", "configs/smoke.toml", "--out", str(tmp_path / "r"), "--device", "cuda:0"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
    assert not (tmp_path / "r" / "resume").exists()
    with pytest.raises(SystemExit) as e:  # argparse: usage line and the error, exit 2
        main(["replay", str(untrained_3m), "--task", "3m", "--device", "gpu"])
    assert e.value.code == 2
    assert "--device: expected auto, cpu, cuda or cuda:N, got 'gpu'" in capsys.readouterr().err


def _weights(path):
    return ckpt.load_checkpoint(path).weights


def _train(out, *extra):
    assert (
        main(
            [
                "train",
                "--config",
                "configs/smoke.toml",
                "--out",
                str(out),
                "--until",
                "300",
                *[a for s in TINY for a in ("--set", s)],
                *extra,
            ]
        )
        == 0
    )


def _evaluations(run):
    """metrics.jsonl without its clock readings."""
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("wall_s", "env_steps_per_s")} for r in records]


def test_training_on_the_named_cpu_equals_training_without_a_device(tmp_path, capsys):
    _train(tmp_path / "plain")
    _train(tmp_path / "cpu", "--device", "cpu")
    capsys.readouterr()
    for part in ("model", "resume"):  # weights, target network, explainer
        a, b = _weights(tmp_path / "plain" / part), _weights(tmp_path / "cpu" / part)
        assert a.keys() == b.keys() and any(k.startswith("explainer.") for k in a)
        for k in a:
            assert torch.equal(a[k], b[k]), (part, k)
    a = ckpt.load_checkpoint(tmp_path / "plain" / "resume")
    b = ckpt.load_checkpoint(tmp_path / "cpu" / "resume")
    assert a.train_state["updates"] > 0 and a.train_state["env_steps"] >= 300
    assert {k: v for k, v in a.train_state.items() if k not in ("wall_time", "cpu_time", "history")} == {
        k: v for k, v in b.train_state.items() if k not in ("wall_time", "cpu_time", "history")
    }
    assert _evaluations(tmp_path / "plain") == _evaluations(tmp_path / "cpu")
    # the device is a runtime setting: not in the run's config, and a resume may name another
    assert "device" not in json.dumps(a.config["train_config"])
    assert (
        ckpt.load_checkpoint(tmp_path / "plain" / "model").config
        == ckpt.load_checkpoint(tmp_path / "cpu" / "model").config
    )


def test_a_run_resumed_with_a_device_continues_exactly(tmp_path):
    from mcrr_core.learn.config import load_config

    cfg = load_config("configs/smoke.toml", TINY + ["run.total_env_steps=600"])
    straight = Trainer(cfg, tmp_path / "a", log=lambda *_: None)
    straight.train()
    paused = Trainer(
        load_config("configs/smoke.toml", TINY + ["run.total_env_steps=600"]), tmp_path / "b", log=lambda *_: None
    )
    paused.train(stop_after_iterations=3)
    resumed = Trainer.resume(tmp_path / "b", log=lambda *_: None, device=CPU)
    assert module_device(resumed.model) == CPU and resumed.device == CPU
    resumed.train()
    for (k, a), (_, b) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    assert straight.last_eval == resumed.last_eval


def test_evaluation_on_the_named_cpu_equals_evaluation_without_a_device(untrained_3m, capsys):
    plain = evaluate_checkpoint(load_trained(untrained_3m), "3m", episodes=4, seeds=(0, 1), epsilon=0.2)
    on_cpu = load_trained(untrained_3m, CPU)
    assert module_device(on_cpu.model) == CPU and module_device(on_cpu.forward_model) == CPU
    assert evaluate_checkpoint(on_cpu, "3m", episodes=4, seeds=(0, 1), epsilon=0.2) == plain
    lines = []
    for extra in ([], ["--device", "cpu"], ["--device", "auto"]):
        assert main(["evaluate", str(untrained_3m), "--task", "4m", "--episodes", "4", "--json", *extra]) == 0
        lines.append(capsys.readouterr().out)
    assert json.loads(lines[0])["episodes"] == 4
    if not torch.cuda.is_available():  # auto is the CPU here
        assert lines[0] == lines[1] == lines[2]
    else:
        assert lines[0] == lines[1]


def test_replay_on_the_named_cpu_equals_replay_without_a_device(untrained_m_with_unseen, tmp_path):
    from mcrr_core.replay.runner import replay_checkpoint

    quiet = lambda *_: None  # noqa: E731
    a = replay_checkpoint(
        untrained_m_with_unseen, "9m_vs_10m", episodes=1, seed=2, epsilon=0.1, out_dir=tmp_path / "a", log=quiet
    )[0]
    b = replay_checkpoint(
        untrained_m_with_unseen,
        "9m_vs_10m",
        episodes=1,
        seed=2,
        epsilon=0.1,
        out_dir=tmp_path / "b",
        log=quiet,
        device=CPU,
    )[0]
    assert a.n_steps > 1 and a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    drop = ("created_unix",)
    assert {k: v for k, v in a.header.items() if k not in drop} == {k: v for k, v in b.header.items() if k not in drop}


def test_transfer_on_the_named_cpu_fits_the_same_representation(untrained_m_with_unseen, tmp_path):
    from mcrr_core.learn.transfer import transfer_tasks

    fitted = []
    for name, device in (("plain", None), ("cpu", CPU)):
        path = shutil.copytree(untrained_m_with_unseen, tmp_path / name)  # transfer writes into it
        loaded = load_trained(path, device)
        loaded.cfg.task_rep.transfer_steps, loaded.cfg.task_rep.transfer_iterations = 200, 4
        fitted.append(transfer_tasks(loaded, ["3m"], seed=1, log=lambda *_: None)["3m"])
    assert fitted[0]["fit_loss"] is not None and fitted[0] == fitted[1]


def test_bench_train_rows_name_the_device_given():
    from mcrr_core.bench import bench_train_config

    rows = bench_train_config("configs/smoke.toml", iterations=1, overrides=TINY, device=CPU)
    assert [r["task"] for r in rows] == ["3m", "5m", "all"]
    assert all(r["device"] == "cpu" and r["env_steps_per_s"] > 0 for r in rows)


@pytest.mark.parametrize(
    "command",
    [
        ["train", "--config", "configs/smoke.toml"],
        ["evaluate", "ck", "--task", "3m"],
        ["replay", "ck", "--task", "3m"],
        ["transfer", "ck", "--task", "5m"],
        ["finetune", "ck", "--task", "5m"],
        ["bench", "train"],
    ],
)
def test_each_command_that_runs_networks_takes_a_device(command):
    from mcrr_core.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(command + ["--device", "cuda:1"]).device == "cuda:1"
    assert parser.parse_args(command).device is None  # no flag: the CPU, as always
