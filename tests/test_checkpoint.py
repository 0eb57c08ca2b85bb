"""Tests for mcrr_core.checkpoint and mcrr_core.atomic_io."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import random

import numpy as np
import pytest
import torch
from torch import nn

from mcrr_core import __version__, atomic_io
from mcrr_core.checkpoint import (
    FORMAT_NAME,
    FORMAT_VERSION,
    CheckpointError,
    capture_rng_state,
    collect_weights,
    flatten_optimizer_state,
    load_checkpoint,
    load_weights_into,
    make_provenance,
    restore_rng_state,
    save_checkpoint,
    unflatten_optimizer_state,
)

# --------------------------------------------------------------------------------------------
# Fixtures and helpers
# --------------------------------------------------------------------------------------------


class TinyNet(nn.Module):
    """A small model with parameters of several shapes, a GRU and a buffer."""

    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(5, 8)
        self.gru = nn.GRUCell(8, 8)
        self.head = nn.Linear(8, 3)
        self.register_buffer("counter", torch.tensor([3], dtype=torch.int64))

    def forward(self, x):
        return self.head(self.gru(torch.relu(self.fc(x))))


def make_model(seed: int = 0) -> TinyNet:
    torch.manual_seed(seed)
    return TinyNet()


def train_step(model: nn.Module, opt: torch.optim.Optimizer, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(4, 5, generator=gen)
    loss = model(x).pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()


def trained(seed: int = 0, steps: int = 3):
    model = make_model(seed)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)
    for i in range(steps):
        train_step(model, opt, 100 + i)
    return model, opt


TASK_REPS = {
    "3m": {"z": [1.0, 0.0, 0.0], "weights": None, "kind": "source"},
    "5m_vs_6m": {"z": [0.0, 1.0, 0.0], "weights": None, "kind": "source"},
    "8m": {"z": [0.0, 0.0, 1.0], "weights": None, "kind": "source"},
    "4m_vs_5m": {
        "z": [0.25, 0.7, 0.05],
        "weights": {"3m": 0.25, "5m_vs_6m": 0.7, "8m": 0.05},
        "kind": "fitted",
        "fit_loss": 0.125,
    },
}
CONFIG = {
    "variant": "mcrr",
    "embed_dim": 64,
    "role_dim": 32,
    "k_clusters": 3,
    "source_tasks": ["3m", "5m_vs_6m", "8m"],
    "unseen_tasks": ["4m_vs_5m"],
    "lr": 5e-4,
    "nested": {"betas": [0.9, 0.999]},
}


def save_example(path, model=None, opt=None, **overrides):
    """Save a complete checkpoint of ``model``/``opt`` (fresh ones by default)."""
    if model is None:
        model, opt = trained()
    kwargs = dict(
        config=CONFIG,
        weights=collect_weights(model),
        task_reps=TASK_REPS,
        train_state={"step": 1234, "episode": 56, "rng": capture_rng_state()},
        optimizer_state=opt.state_dict(),
        provenance=make_provenance(
            seeds=[1, 2],
            steps={"env": 1234, "train": 56},
            wall_time_s=12.5,
            cpu_time_s=30.25,
            evaluation={"3m": {"win_rate": 0.5, "return": 12.0}},
            command=["mcrr", "train"],
        ),
        extra_tensors={
            "buffers": {"obs": torch.arange(24, dtype=torch.float32).view(2, 3, 4), "mask": torch.tensor([True, False])}
        },
    )
    kwargs.update(overrides)
    return save_checkpoint(path, **kwargs)


def tree_digest(path) -> dict[str, str]:
    """sha256 of every file under ``path`` (to prove a directory is byte-for-byte unchanged)."""
    out = {}
    for root, _dirs, files in os.walk(path):
        for name in files:
            full = os.path.join(root, name)
            out[os.path.relpath(full, path)] = hashlib.sha256(open(full, "rb").read()).hexdigest()
    return out


def leftovers(path) -> list[str]:
    """Temporary siblings of ``path`` left behind by a write."""
    return sorted(
        p.name
        for p in path.parent.iterdir()
        if p.name.startswith(path.name + atomic_io.TMP_MARK) or p.name.startswith(path.name + atomic_io.OLD_MARK)
    )


def assert_one_line(exc_info) -> str:
    message = str(exc_info.value)
    assert "\n" not in message and message.strip() == message
    return message


def assert_state_dicts_equal(a, b):
    """Exact equality of (nested) optimiser state dicts, tensors compared bitwise."""
    assert type(a) is type(b), (a, b)
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_state_dicts_equal(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_state_dicts_equal(x, y)
    else:
        assert a == b


# --------------------------------------------------------------------------------------------
# Round trip
# --------------------------------------------------------------------------------------------


def test_round_trip_is_exact(tmp_path):
    model, opt = trained()
    weights = collect_weights(model)
    weights["half"] = torch.randn(2, 2).half()
    weights["scalar"] = torch.tensor(2.5, dtype=torch.float64)
    weights["empty"] = torch.zeros(0, 3)
    path = save_example(tmp_path / "ckpt", model, opt, weights=weights)
    ckpt = load_checkpoint(path)

    assert ckpt.weights.keys() == weights.keys()
    for k, v in weights.items():
        assert ckpt.weights[k].dtype == v.dtype and torch.equal(ckpt.weights[k], v), k
    assert ckpt.config == CONFIG
    assert ckpt.task_reps == TASK_REPS
    assert ckpt.train_state["step"] == 1234 and ckpt.train_state["episode"] == 56
    assert ckpt.extra_tensors.keys() == {"buffers"}
    assert torch.equal(ckpt.extra_tensors["buffers"]["obs"], torch.arange(24, dtype=torch.float32).view(2, 3, 4))
    assert ckpt.extra_tensors["buffers"]["mask"].tolist() == [True, False]
    assert_state_dicts_equal(ckpt.optimizer_state, opt.state_dict())

    prov = ckpt.provenance
    assert prov["code_version"] == __version__
    assert "git_commit" in prov and (prov["git_commit"] is None or len(prov["git_commit"]) == 40)
    assert prov["command"] == ["mcrr", "train"] and prov["seeds"] == [1, 2]
    assert prov["steps"] == {"env": 1234, "train": 56}
    assert prov["wall_time_s"] == 12.5 and prov["cpu_time_s"] == 30.25
    assert prov["evaluation"]["3m"]["win_rate"] == 0.5

    manifest = ckpt.manifest
    assert manifest["format"] == FORMAT_NAME and manifest["format_version"] == FORMAT_VERSION
    listed = set(manifest["files"])
    assert listed == {
        "config.json",
        "weights.safetensors",
        "task_reps.json",
        "provenance.json",
        "train_state.json",
        "optimizer.safetensors",
        "optimizer.json",
        "buffers.safetensors",
    }
    assert sorted(os.listdir(path)) == sorted(listed | {"manifest.json"})
    assert leftovers(path) == []


def test_restored_optimizer_takes_the_same_next_step(tmp_path):
    model, opt = trained()
    save_example(tmp_path / "ckpt", model, opt)
    ckpt = load_checkpoint(tmp_path / "ckpt")

    resumed = make_model(seed=99)  # different init: everything must come from the checkpoint
    load_weights_into(resumed, ckpt.weights)
    resumed_opt = torch.optim.Adam(resumed.parameters(), lr=1.0)  # wrong lr, overwritten
    resumed_opt.load_state_dict(ckpt.optimizer_state)
    assert_state_dicts_equal(resumed_opt.state_dict(), opt.state_dict())

    train_step(model, opt, seed=7)
    train_step(resumed, resumed_opt, seed=7)
    for (name, a), (_, b) in zip(model.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), name


def test_optimizer_flattening_handles_several_optimizers():
    model = make_model()
    adam = torch.optim.Adam(model.fc.parameters(), lr=1e-3, amsgrad=True)
    sgd = torch.optim.SGD(model.head.parameters(), lr=0.1, momentum=0.9)
    for opt in (adam, sgd):
        train_step(model, opt, seed=1)
    named = {"agent": adam.state_dict(), "mixer": sgd.state_dict()}
    tensors, meta = flatten_optimizer_state(named)
    json.dumps(meta, allow_nan=False)  # metadata is plain JSON
    assert_state_dicts_equal(unflatten_optimizer_state(tensors, json.loads(json.dumps(meta))), named)
    with pytest.raises(CheckpointError, match="state_dict"):
        flatten_optimizer_state({"agent": {"not": "a state dict"}})


def test_checkpoint_without_optional_parts(tmp_path):
    model = make_model()
    save_checkpoint(
        tmp_path / "c",
        config={"a": 1},
        weights=collect_weights(model),
        task_reps={"3m": {"z": np.eye(2)[0], "weights": None, "kind": "source"}},
        provenance={"seeds": [0]},
    )
    ckpt = load_checkpoint(tmp_path / "c")
    assert ckpt.train_state is None and ckpt.optimizer_state is None
    assert ckpt.extra_tensors == {} and ckpt.metrics is None
    assert ckpt.task_reps["3m"]["z"] == [1.0, 0.0]  # numpy vector stored as a list
    assert ckpt.provenance["code_version"] == __version__  # filled in when absent


def test_saving_again_replaces_the_checkpoint(tmp_path):
    path = tmp_path / "ckpt"
    save_example(path, config={"version": 1})
    save_example(path, config={"version": 2})
    assert load_checkpoint(path).config == {"version": 2}
    assert leftovers(path) == []


def test_fallback_swap_without_rename_exchange(tmp_path, monkeypatch):
    path = tmp_path / "ckpt"
    save_example(path, config={"version": 1})
    monkeypatch.setattr(atomic_io, "_exchange", lambda a, b: False)
    save_example(path, config={"version": 2})
    assert load_checkpoint(path).config == {"version": 2}
    assert leftovers(path) == []


def test_metrics_log_is_copied(tmp_path):
    log = tmp_path / "metrics.jsonl"
    atomic_io.append_jsonl(log, {"step": 1, "td_loss": 0.5})
    atomic_io.append_jsonl(log, {"step": 2, "td_loss": 0.25})
    save_example(tmp_path / "ckpt", metrics_jsonl=log)
    assert load_checkpoint(tmp_path / "ckpt").metrics == [{"step": 1, "td_loss": 0.5}, {"step": 2, "td_loss": 0.25}]


# --------------------------------------------------------------------------------------------
# Damaged and foreign checkpoints
# --------------------------------------------------------------------------------------------


def test_truncated_weights_file_is_named(tmp_path):
    path = save_example(tmp_path / "ckpt")
    weights = path / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:-10])
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(path)
    message = assert_one_line(exc_info)
    assert "weights.safetensors" in message and "truncated" in message


@pytest.mark.parametrize(
    "name", ["weights.safetensors", "config.json", "optimizer.safetensors", "buffers.safetensors", "train_state.json"]
)
def test_flipped_byte_fails_the_checksum(tmp_path, name):
    path = save_example(tmp_path / "ckpt")
    target = path / name
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(path)
    message = assert_one_line(exc_info)
    assert name in message and "sha256" in message


def test_missing_listed_file_is_named(tmp_path):
    path = save_example(tmp_path / "ckpt")
    (path / "task_reps.json").unlink()
    with pytest.raises(CheckpointError, match="task_reps.json is missing"):
        load_checkpoint(path)


def test_corrupt_safetensors_with_matching_manifest_is_named(tmp_path):
    # Damage that the checksum cannot catch (manifest rewritten to match): parsing must.
    path = save_example(tmp_path / "ckpt")
    bad = b"\x08\x00\x00\x00\x00\x00\x00\x00{garbage"
    (path / "weights.safetensors").write_bytes(bad)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"]["weights.safetensors"] = {"sha256": hashlib.sha256(bad).hexdigest(), "size": len(bad)}
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(path)
    assert "weights.safetensors: not a valid safetensors file" in assert_one_line(exc_info)


def test_missing_manifest_is_not_a_checkpoint(tmp_path):
    path = save_example(tmp_path / "ckpt")
    (path / "manifest.json").unlink()
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(path)
    assert "not an mcrr checkpoint" in assert_one_line(exc_info)


def test_foreign_directory_is_not_a_checkpoint(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(tmp_path / "other")
    message = assert_one_line(exc_info)
    assert "not an mcrr checkpoint" in message and "'something-else'" in message


def test_unparsable_manifest_is_named(tmp_path):
    path = save_example(tmp_path / "ckpt")
    (path / "manifest.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="manifest.json: not valid JSON"):
        load_checkpoint(path)


def test_version_mismatch_says_found_and_expected(tmp_path):
    path = save_example(tmp_path / "ckpt")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["format_version"] = FORMAT_VERSION + 1
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError) as exc_info:
        load_checkpoint(path)
    message = assert_one_line(exc_info)
    assert f"format_version {FORMAT_VERSION + 1}" in message
    assert f"expected {FORMAT_VERSION}" in message


def test_missing_directory(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope")


def test_refuses_to_overwrite_a_foreign_directory(tmp_path):
    other = tmp_path / "results"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(CheckpointError, match="refusing to overwrite"):
        save_example(other)
    assert (other / "precious.txt").read_text() == "keep me"


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"config": {"lr": float("nan")}}, "config.json.lr: non-finite"),
        ({"config": {"obj": object()}}, "config.json.obj: value of type object"),
        ({"task_reps": {"3m": {"z": [1.0], "weights": None, "kind": "target"}}}, "kind"),
        ({"task_reps": {"3m": {"z": ["a"], "weights": None, "kind": "source"}}}, r"\['3m'\]\.z"),
        ({"task_reps": {"3m": {"z": [float("nan")], "weights": None, "kind": "source"}}}, "finite"),
        (
            {
                "task_reps": {
                    "3m": {"z": [1.0], "weights": None, "kind": "source"},
                    "new": {"z": [1.0], "weights": {"9m": 1.0}, "kind": "fitted"},
                }
            },
            r"\[9m\] are not source tasks",
        ),
        (
            {
                "task_reps": {
                    "3m": {"z": [1.0, 0.0], "weights": None, "kind": "source"},
                    "8m": {"z": [1.0], "weights": None, "kind": "source"},
                }
            },
            "same length",
        ),
        ({"weights": {"w": [1.0, 2.0]}}, "weights.safetensors: entry 'w' is a list"),
        ({"extra_tensors": {"weights": {}}}, "group name 'weights'"),
    ],
)
def test_bad_input_is_rejected_before_touching_disk(tmp_path, overrides, match):
    with pytest.raises(CheckpointError, match=match) as exc_info:
        save_example(tmp_path / "ckpt", **overrides)
    assert_one_line(exc_info)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------
# Full disk / failures during save
# --------------------------------------------------------------------------------------------


def _count_writes(monkeypatch, tmp_path) -> int:
    """Number of low-level write calls a complete save makes."""
    calls = []
    real = atomic_io._write_all
    monkeypatch.setattr(atomic_io, "_write_all", lambda fd, data: (calls.append(1), real(fd, data)))
    save_example(tmp_path / "probe")
    monkeypatch.setattr(atomic_io, "_write_all", real)
    return len(calls)


def test_full_disk_at_every_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = save_example(tmp_path / "ckpt", config={"version": 1})
    before = tree_digest(path)
    n_writes = _count_writes(monkeypatch, tmp_path)
    assert n_writes >= 8  # one per file, manifest last
    real = atomic_io._write_all

    for fail_at in range(n_writes):
        calls = []

        def write_then_fill_disk(fd, data, fail_at=fail_at, calls=calls):
            if len(calls) == fail_at:
                # Write part of the data, as a real full disk does, then fail.
                os.write(fd, bytes(memoryview(data)[: len(data) // 2]))
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            calls.append(1)
            real(fd, data)

        monkeypatch.setattr(atomic_io, "_write_all", write_then_fill_disk)
        with pytest.raises(CheckpointError) as exc_info:
            save_example(path, config={"version": 2})
        monkeypatch.setattr(atomic_io, "_write_all", real)

        message = assert_one_line(exc_info)
        assert "No space left on device" in message and str(path) in message
        assert isinstance(exc_info.value.__cause__, OSError)
        assert exc_info.value.__cause__.errno == errno.ENOSPC
        assert tree_digest(path) == before, fail_at
        assert load_checkpoint(path).config == {"version": 1}
        assert leftovers(path) == [], fail_at


@pytest.mark.parametrize("exchange_supported", [True, False])
def test_failure_while_swapping_keeps_the_previous_checkpoint(tmp_path, monkeypatch, exchange_supported):
    path = save_example(tmp_path / "ckpt", config={"version": 1})
    before = tree_digest(path)
    if exchange_supported:

        def broken_exchange(a, b):
            raise OSError(errno.EIO, os.strerror(errno.EIO))

        monkeypatch.setattr(atomic_io, "_exchange", broken_exchange)
    else:
        # Two-rename fallback: the first rename (old -> backup) works, the second fails.
        monkeypatch.setattr(atomic_io, "_exchange", lambda a, b: False)
        real_rename, calls = os.rename, []

        def rename(src, dst):
            calls.append(1)
            if len(calls) == 2:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real_rename(src, dst)

        monkeypatch.setattr(atomic_io.os, "rename", rename)

    with pytest.raises(CheckpointError):
        save_example(path, config={"version": 2})
    monkeypatch.undo()
    assert tree_digest(path) == before
    assert leftovers(path) == []


def test_crash_between_fallback_renames_is_recovered(tmp_path):
    # State left by a crash after "ckpt -> ckpt.old-X" but before "ckpt.tmp-Y -> ckpt".
    path = save_example(tmp_path / "ckpt", config={"version": 1})
    os.rename(path, tmp_path / ("ckpt" + atomic_io.OLD_MARK + "abc"))
    (tmp_path / ("ckpt" + atomic_io.TMP_MARK + "def")).mkdir()
    assert load_checkpoint(path).config == {"version": 1}
    save_example(path, config={"version": 2})  # also cleans the stale temporary directory
    assert load_checkpoint(path).config == {"version": 2}
    assert leftovers(path) == []


# --------------------------------------------------------------------------------------------
# atomic_io
# --------------------------------------------------------------------------------------------


def test_atomic_file_writes(tmp_path):
    target = tmp_path / "report.json"
    atomic_io.write_json_atomic(target, {"b": 1, "a": [1, 2]})
    assert json.loads(target.read_text()) == {"a": [1, 2], "b": 1}
    atomic_io.write_text_atomic(target, "hello")
    assert target.read_text() == "hello"
    with pytest.raises(ValueError):
        atomic_io.write_json_atomic(target, {"x": float("inf")})
    assert target.read_text() == "hello"
    assert os.listdir(tmp_path) == ["report.json"]


def test_full_disk_leaves_the_original_file(tmp_path, monkeypatch):
    target = tmp_path / "report.json"
    target.write_text("original")

    def full(fd, data):
        os.write(fd, b"par")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic_io, "_write_all", full)
    with pytest.raises(atomic_io.AtomicWriteError) as exc_info:
        atomic_io.write_bytes_atomic(target, b"new contents")
    message = assert_one_line(exc_info)
    assert str(target) in message and "No space left on device" in message
    assert exc_info.value.errno == errno.ENOSPC
    assert target.read_text() == "original"
    assert os.listdir(tmp_path) == ["report.json"]


def test_append_jsonl_is_line_complete(tmp_path, monkeypatch):
    log = tmp_path / "metrics.jsonl"
    atomic_io.append_jsonl(log, {"step": 1})
    with open(log, "ab") as f:
        f.write(b'{"step": 2, "tor')  # a crash mid-line
    atomic_io.append_jsonl(log, {"step": 3})
    assert log.read_bytes().endswith(b'"tor\n{"step":3}\n')
    assert atomic_io.read_jsonl(log) == [{"step": 1}, {"step": 3}]

    size = log.stat().st_size

    def full(fd, data):
        os.write(fd, data[:3])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic_io, "_write_all", full)
    with pytest.raises(atomic_io.AtomicWriteError, match="metrics.jsonl"):
        atomic_io.append_jsonl(log, {"step": 4})
    assert log.stat().st_size == size  # partial line rolled back


# --------------------------------------------------------------------------------------------
# RNG state
# --------------------------------------------------------------------------------------------


def _draw(gen: np.random.Generator):
    return (
        random.random(),
        random.gauss(0, 1),
        np.random.rand(3).tolist(),
        np.random.randn(),
        torch.rand(3).tolist(),
        torch.randn(2).tolist(),
        gen.random(2).tolist(),
    )


def test_rng_state_round_trip_through_a_checkpoint(tmp_path):
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    gens = {"env": np.random.default_rng(4), "philox": np.random.Generator(np.random.Philox(5))}
    random.gauss(0, 1)  # leave a cached gauss value in python's state
    state = capture_rng_state(gens)
    expected = [_draw(gens["env"]), _draw(gens["philox"])]

    save_example(tmp_path / "ckpt", train_state={"step": 10, "rng": state})
    loaded = load_checkpoint(tmp_path / "ckpt").train_state
    assert loaded == {"step": 10, "rng": state}  # stored as plain JSON

    random.seed(999)
    np.random.seed(999)
    torch.manual_seed(999)
    fresh = {"env": np.random.default_rng(0), "philox": np.random.Generator(np.random.Philox(0))}
    restore_rng_state(loaded["rng"], fresh)
    assert [_draw(fresh["env"]), _draw(fresh["philox"])] == expected


def test_bad_rng_state_is_a_checkpoint_error():
    with pytest.raises(CheckpointError, match="RNG state"):
        restore_rng_state({"python": [1, 2]})


# --------------------------------------------------------------------------------------------
# load_weights_into
# --------------------------------------------------------------------------------------------


def test_load_weights_into_reports_bad_keys():
    source = collect_weights(make_model(1))
    weights = dict(source)
    del weights["fc.bias"]
    weights["extra.weight"] = torch.zeros(1)
    weights["head.weight"] = torch.zeros(4, 8)
    target = make_model(2)
    before = collect_weights(target)
    before = {k: v.clone() for k, v in before.items()}
    with pytest.raises(CheckpointError) as exc_info:
        load_weights_into(target, weights)
    message = assert_one_line(exc_info)
    assert "missing keys [fc.bias]" in message
    assert "unexpected keys [extra.weight]" in message
    assert "head.weight: checkpoint (4, 8) vs model (3, 8)" in message
    for k, v in collect_weights(target).items():  # nothing was modified
        assert torch.equal(v, before[k])

    weights["head.weight"] = source["head.weight"]
    missing, unexpected = load_weights_into(target, weights, strict=False)
    assert missing == ["fc.bias"] and unexpected == ["extra.weight"]
    assert torch.equal(target.fc.weight, source["fc.weight"])


def test_load_weights_into_a_dict_of_modules():
    nets = {"agent": make_model(1), "mixer": nn.Linear(3, 1)}
    weights = collect_weights(nets)
    assert "agent.fc.weight" in weights and "mixer.bias" in weights
    fresh = {"agent": make_model(2), "mixer": nn.Linear(3, 1)}
    load_weights_into(fresh, weights)
    for k, v in collect_weights(fresh).items():
        assert torch.equal(v, weights[k]), k
    # nn.ModuleDict uses the same key layout.
    load_weights_into(nn.ModuleDict(fresh), weights)
    with pytest.raises(CheckpointError, match=r"missing keys \[mixer.bias, mixer.weight\]"):
        load_weights_into(fresh, {k: v for k, v in weights.items() if k.startswith("agent.")})
