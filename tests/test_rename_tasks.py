"""Renaming a run's tasks (tools/rename_run_tasks.py): a run on a map file's collision
variants becomes the run of the paper's tasks under the run rule unit_separation, plays exactly
the same episodes, keeps every number, resumes, and is refused where the games would differ."""

import importlib.util
import json
from pathlib import Path

import pytest

from mcrr_core.learn.config import config_from_dict
from mcrr_core.learn.evaluation import evaluate_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.trainer import Trainer

TOOL = Path(__file__).resolve().parent.parent / "tools" / "rename_run_tasks.py"
_spec = importlib.util.spec_from_file_location("rename_run_tasks", TOOL)
rename_tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rename_tool)
rename_run_tasks, rename_values = rename_tool.rename_run_tasks, rename_tool.rename_values

FILE = "examples/maps/unit_separation.toml"
NAMES = {f"{FILE}:5m_sep": "5m", f"{FILE}:5m_vs_6m_sep": "5m_vs_6m"}


def quiet(*_):
    pass


@pytest.fixture(scope="module")
def variant_run(tmp_path_factory):
    """A tiny mcrr run on two collision-variant maps, paused: resume/ and model/ (best/ once an evaluation wins)."""
    out = tmp_path_factory.mktemp("variant-run")
    cfg = config_from_dict(
        {
            "run": {"name": "sep", "source_tasks": list(NAMES), "seed": 2, "total_env_steps": 1200, "threads": 1},
            "model": {"hidden": 16, "heads": 2, "role_dim": 8, "task_dim": 4, "mixer_embed": 8},
            "train": {
                "envs_per_task": 4,
                "episodes_per_iteration": 4,
                "batch_episodes": 4,
                "buffer_episodes": 32,
                "role_interval": 2,
                "target_update_episodes": 20,
                "eval_interval_steps": 300,
                "eval_episodes": 4,
                "save_interval_steps": 100_000,
                "save_buffers": False,
                "resume_exact": False,
            },
            "task_rep": {"explore_steps": 200, "explainer_iterations": 2, "explainer_batch": 16},
        }
    )
    Trainer(cfg, out, log=quiet).train(until_env_steps=600)
    return out


def test_rename_values_replaces_whole_names_only():
    obj = {"a:5m_sep": [("a:5m_sep", 1.5)], "text": "a:5m_sep and more", "n": 3}
    assert rename_values(obj, {"a:5m_sep": "5m"}) == {"5m": [("5m", 1.5)], "text": "a:5m_sep and more", "n": 3}


def test_the_renamed_run_is_the_same_run_under_the_rule(variant_run, tmp_path):
    dst = tmp_path / "renamed"
    written = rename_run_tasks(variant_run, dst, NAMES, {"unit_separation": True}, "renamed")
    assert {"model", "resume"} <= {p.name for p in written} <= {"model", "best", "resume"}
    old, new = load_trained(variant_run / "model"), load_trained(dst / "model")
    assert new.source_tasks == ["5m", "5m_vs_6m"] and new.cfg.env.unit_separation
    assert new.cfg.run.name == "renamed" and new.checkpoint.provenance["renamed"]["tasks"] == NAMES
    for before, after in NAMES.items():
        assert new.checkpoint.task_reps[after] == old.checkpoint.task_reps[before]
        kwargs = dict(episodes=8, seeds=(0,), epsilon=0.5)
        a, b = evaluate_checkpoint(old, before, **kwargs), evaluate_checkpoint(new, after, **kwargs)
        assert a["per_seed"] == b["per_seed"]
    for log in (dst / "metrics.jsonl", dst / "model" / "metrics.jsonl"):
        records = [json.loads(line) for line in log.read_text().splitlines()]
        original = [json.loads(line) for line in (variant_run / "metrics.jsonl").read_text().splitlines()]
        assert records == [rename_values(r, NAMES) for r in original]
        assert set(records[-1]["eval"]) == {"5m", "5m_vs_6m"}
    # the renamed resume/ continues the run, now on the paper's names under the rule
    again = Trainer.resume(dst, log=quiet)
    assert [slot.name for slot in again.tasks] == ["5m", "5m_vs_6m"]
    assert all(slot.env.map.unit_separation for slot in again.tasks)
    steps = again.env_steps
    again.train()
    assert again.env_steps >= 1200 > steps


def test_renaming_is_refused_where_the_games_differ(variant_run, tmp_path):
    with pytest.raises(
        ValueError,
        match=r"5m_sep -> 5m: not the same game under the new rules "
        r"\(differs in unit_separation\)",
    ):
        # the file's maps set collisions, the maps' default: turning them off makes another game
        rename_run_tasks(variant_run, tmp_path / "a", NAMES, {"unit_separation": False})
    with pytest.raises(ValueError, match=r"'3m' is not one of its source tasks"):
        rename_run_tasks(variant_run, tmp_path / "b", {"3m": "4m"}, {"unit_separation": True})
    with pytest.raises(ValueError, match=r"env.collide: unknown rule"):
        rename_run_tasks(variant_run, tmp_path / "c", NAMES, {"collide": True})
    with pytest.raises(ValueError, match=r"name one task twice"):
        rename_run_tasks(variant_run, tmp_path / "e", {f"{FILE}:5m_sep": f"{FILE}:5m_vs_6m_sep"})
    assert not any((tmp_path / d).exists() for d in "abce")  # refused before writing anything
    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match=r"d: exists; give a new directory"):
        rename_run_tasks(variant_run, tmp_path / "d", NAMES, {"unit_separation": True})
