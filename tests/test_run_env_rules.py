"""A run's [env] rules (config section env) replace the maps' own rule fields on every task of the
run: its training, its evaluations, and what its checkpoint later evaluates, transfers and replays."""

import copy

import pytest

from mcrr_core.env.maps import get_map
from mcrr_core.learn.config import config_from_dict, load_config, read_checkpoint_config
from mcrr_core.learn.evaluation import evaluate_checkpoint
from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.trainer import Trainer
from mcrr_core.learn.transfer import _stage_key

SEPARATION_FILE = "examples/maps/unit_separation.toml"
NO_COLLISIONS_5M = """series = "M"
[maps.5m_overlap]
allies = { marine = 5 }
enemies = { marine = 5 }
limit = 70
difficulty = "Easy"
unit_separation = false
"""


def no_collisions_map(tmp_path) -> str:
    """A map file's 5m without collisions: the game 5m plays under the run rule unit_separation = false."""
    path = tmp_path / "overlap.toml"
    path.write_text(NO_COLLISIONS_5M)
    return f"{path}:5m_overlap"


def untrained_5m_checkpoint(tmp_path):
    """A small random single-task (qmix) checkpoint on 5m, for playing episodes under rules."""
    return save_untrained_checkpoint(
        tmp_path / "q", variant="qmix", source_tasks=("5m",), hidden=16, heads=2, role_dim=8, mixer_embed=8
    )


def test_rules_replace_the_maps_values_and_empty_rules_keep_them():
    cfg = load_config("configs/M-collisions.toml")
    assert cfg.env.unit_separation
    for task in cfg.run.source_tasks:
        played = cfg.task_map(task)
        assert played.name == task and played.unit_separation
        # the same map as the example file's collision variant, on which the shipped collision runs were trained
        assert played.game() == get_map(f"{SEPARATION_FILE}:{task}_sep").game()
    plain = load_config("configs/M.toml")
    assert plain.task_map("5m_vs_6m") is get_map("5m_vs_6m")
    # a rule set to the map's default value changes nothing; one set elsewhere still applies
    cfg.env.opponent = "hold_position"
    assert cfg.task_map("3m").opponent == "hold_position" and cfg.task_map("3m").unit_separation


@pytest.mark.parametrize(
    "table, error",
    [
        ({"opponent": "rush"}, r"env.opponent: expected one of attack_move, hold_position, smax_heuristic"),
        ({"opponent_decides": "second"}, r"env.opponent_decides: expected one of loop, step"),
        ({"unit_separation": "yes"}, r"env.unit_separation: expected bool"),
        ({"collisions": True}, r"env.collisions: unknown field"),
    ],
)
def test_bad_rules_name_the_field(table, error):
    with pytest.raises(ValueError, match=error):
        config_from_dict({"run": {"source_tasks": ["3m"]}, "env": table})


def test_a_run_trains_under_its_rules_and_its_checkpoint_keeps_them(tmp_path):
    cfg = config_from_dict(
        {
            "run": {"name": "rules", "variant": "qmix", "source_tasks": ["3m"], "total_env_steps": 200, "threads": 1},
            "model": {"hidden": 16, "heads": 2, "role_dim": 8, "task_dim": 4, "mixer_embed": 8},
            "train": {
                "envs_per_task": 4,
                "episodes_per_iteration": 4,
                "batch_episodes": 4,
                "buffer_episodes": 16,
                "eval_interval_steps": 100_000,
                "eval_episodes": 4,
            },
            "env": {"unit_separation": False},
        }
    )
    trainer = Trainer(cfg, tmp_path, log=lambda *_: None)
    assert not trainer.tasks[0].env.map.unit_separation and trainer.tasks[0].env.map.cooldown_jitter
    loaded = load_trained(trainer.train())
    assert loaded.cfg.env.unit_separation is False and not loaded.cfg.task_map("3m").unit_separation
    assert loaded.cfg.task_map("3m").random_unit_order  # the switches it left unset: the maps'
    # a checkpoint from before the section (its config.json has no env table) keeps the rules of its
    # time: no collisions, exact cooldowns, simultaneous resolution
    old = read_checkpoint_config({k: v for k, v in loaded.cfg.to_dict().items() if k != "env"})
    played = old.task_map("3m")
    assert not (played.unit_separation or played.cooldown_jitter or played.random_unit_order)


def test_evaluating_under_the_rule_is_evaluating_on_a_map_that_sets_it(tmp_path):
    """The same weights, evaluated on 5m with the run rule unit_separation = false, play exactly the
    episodes they play on a map file's 5m without collisions; without the rule, other episodes.
    Random actions (epsilon 1) walk the marines into each other, so collisions change the outcome."""
    plain = load_trained(untrained_5m_checkpoint(tmp_path))
    ruled = copy.copy(plain)
    ruled.cfg = copy.deepcopy(plain.cfg)
    ruled.cfg.env.unit_separation = False
    kwargs = dict(episodes=16, seeds=(0, 1), epsilon=1.0)
    with_rule = evaluate_checkpoint(ruled, "5m", **kwargs)
    on_file_map = evaluate_checkpoint(plain, no_collisions_map(tmp_path), **kwargs)
    without = evaluate_checkpoint(plain, "5m", **kwargs)
    keys = ("win_rate", "return", "length", "discounted_return")
    assert [with_rule[k] for k in keys] == [on_file_map[k] for k in keys]
    assert [with_rule[k] for k in keys] != [without[k] for k in keys]


def test_rules_are_part_of_the_cached_task_representation_stage():
    """Exploratory data played under other rules is other data: no shared cache entry."""
    cfg = load_config("configs/M.toml")
    ruled = copy.deepcopy(cfg)
    ruled.env.unit_separation = True
    assert _stage_key(cfg) != _stage_key(ruled)


def test_evaluate_env_flag_plays_under_another_rule(tmp_path, capsys):
    import json

    from mcrr_core.cli import main

    path = untrained_5m_checkpoint(tmp_path)
    args = ["evaluate", str(path), "--task", "5m", "--episodes", "8", "--epsilon", "1", "--json"]
    assert main(args) == 0 and main(args + ["--env", "unit_separation=false"]) == 0
    plain, ruled = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert (plain["rules"], ruled["rules"]) == ("-", "unit separation off")
    reference = evaluate_checkpoint(load_trained(path), no_collisions_map(tmp_path), episodes=8, epsilon=1.0)
    assert ruled["per_seed"] == reference["per_seed"]
    assert main(args + ["--env", "opponent=rush"]) == 2
    assert "env.opponent: expected one of attack_move" in capsys.readouterr().err


def test_replays_name_the_rules_they_were_played_under(tmp_path):
    from mcrr_core.replay.runner import replay_checkpoint
    from viz_app.dashboard.data import scan_recordings

    loaded = load_trained(untrained_5m_checkpoint(tmp_path))
    plain = replay_checkpoint(loaded, "5m", out_dir=tmp_path / "rec" / "plain", log=lambda *_: None)[0]
    loaded.cfg.env.unit_separation = False
    ruled = replay_checkpoint(loaded, "5m", out_dir=tmp_path / "rec" / "ruled", log=lambda *_: None)[0]
    assert (plain.header["map"]["rules"], ruled.header["map"]["rules"]) == ("-", "unit separation off")
    rows = {row.id.split("/")[0]: row for row in scan_recordings(tmp_path / "rec")}
    assert (rows["plain"].rules, rows["ruled"].rules) == ("-", "unit separation off")
