"""Every checkpoint shipped under checkpoints/ loads, matches its config and replays, and the
demo's default checkpoint is one of them. The only test that reads checkpoints/: every other
test runs on checkpoints that tests/conftest.py makes."""

from pathlib import Path

import pytest
import torch

from mcrr_core.learn.config import SWITCH_FIELDS, read_checkpoint_config
from mcrr_core.learn.loading import load_trained
from mcrr_core.replay.runner import replay_checkpoint

ROOT = Path(__file__).resolve().parent.parent / "checkpoints"
SHIPPED = sorted(p.parent for p in ROOT.glob("*/manifest.json"))


def test_checkpoints_are_shipped_with_the_demos_default():
    from viz_app.demo import DEFAULT_CHECKPOINT

    assert SHIPPED, "checkpoints/ holds no trained checkpoint; `make demo` needs one"
    assert ROOT.parent / DEFAULT_CHECKPOINT in SHIPPED, f"{DEFAULT_CHECKPOINT}: `make demo`'s checkpoint is not shipped"


def test_every_shipped_checkpoint_is_listed_in_the_readme():
    listed = (ROOT / "README.md").read_text()
    missing = [p.name for p in SHIPPED if f"`{p.name}`" not in listed]
    assert not missing, f"checkpoints/README.md does not list {missing}"


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_checkpoint_loads_matches_config_and_replays(path, tmp_path):
    torch.set_num_threads(1)
    loaded = load_trained(path)
    cfg = read_checkpoint_config(loaded.checkpoint.config["train_config"])
    assert cfg.run.source_tasks == loaded.source_tasks
    # the rules it was trained with are written in, not left to the maps' defaults
    env = loaded.checkpoint.config["train_config"]["env"]
    assert all(isinstance(env.get(name), bool) for name in SWITCH_FIELDS), env
    missing = [t for t in loaded.series_tasks if not loaded.has_task_rep(t)]
    assert not missing, f"{path.name}: no fitted representation for {missing} (mcrr transfer --unseen)"
    prov = loaded.checkpoint.provenance
    assert prov["steps"]["env_steps"] > 0 and prov["command"] and prov["seeds"]
    assert not any(name.endswith("_buffer.safetensors") for name in loaded.checkpoint.manifest["files"])
    trace = replay_checkpoint(
        loaded, loaded.source_tasks[0], episodes=1, seed=0, out_dir=tmp_path, fit_missing=False, log=lambda *_: None
    )[0]
    assert trace.n_steps > 0 and trace.header["checkpoint"] == path.name
