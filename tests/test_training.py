"""The learning core end to end on tiny runs: every variant trains, resume is exact, the TD
loss falls, checkpoints round-trip, and bad checkpoints fail with one clear line."""

import copy
import json
import shutil

import numpy as np
import pytest
import torch

from mcrr_core import checkpoint as ckpt
from mcrr_core.env.maps import MapError
from mcrr_core.learn.config import config_from_dict, load_config
from mcrr_core.learn.evaluation import evaluate_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.trainer import Trainer


def tiny_config(variant="mcrr", tasks=("3m", "4m"), steps=1500, **train):
    from mcrr_core.env.maps import get_map

    return config_from_dict(
        {
            "run": {
                "name": f"t-{variant}",
                "variant": variant,
                "source_tasks": list(tasks),
                "seed": 3,
                "series": get_map(tasks[0]).series,
                "total_env_steps": steps,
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
                "eval_interval_steps": 1000,
                "eval_episodes": 4,
                "save_interval_steps": 100_000,
                **train,
            },
            "task_rep": {
                "explore_steps": 300,
                "explainer_iterations": 3,
                "explainer_batch": 32,
                "transfer_steps": 300,
                "transfer_iterations": 3,
            },
        }
    )


def quiet(*_):
    pass


@pytest.mark.parametrize(
    "variant,tasks",
    [
        ("mcrr", ("3m", "4m")),
        ("no_role", ("3m", "4m")),
        ("mattar", ("3m", "4m")),
        ("qmix", ("3m",)),
        # the paper's other baselines
        ("refil", ("3m", "4m")),
        ("updet", ("3m",)),
        # the other series: mixed unit types; medivacs heal (MMM2)
        ("mcrr", ("2s3z", "3s5z_vs_3s6z")),
        ("mcrr", ("MMM", "MMM2")),
    ],
)
def test_each_variant_trains_and_evaluates(tmp_path, variant, tasks):
    trainer = Trainer(tiny_config(variant, tasks, steps=800), tmp_path, log=quiet)
    path = trainer.train()
    assert trainer.learner.updates > 0 and np.isfinite(trainer.last_losses["td_loss"])
    loaded = load_trained(path)
    assert loaded.cfg.run.variant == variant
    result = evaluate_checkpoint(loaded, tasks[0], episodes=4)
    assert 0.0 <= result["win_rate"] <= 1.0
    assert set(result["action_share"]) == {"stop", "move", "target"}
    assert sum(result["action_share"].values()) == pytest.approx(1.0, abs=1e-3)
    assert np.isfinite(result["q_tot_start"]) and result["discounted_return"] <= result["return"] + 1e-6
    records = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert records and set(records[-1]["eval"]) == set(tasks)
    # each task's mean update statistics since the previous evaluation; together, every update
    counted = sum(stats["updates"] for r in records for stats in r["task_losses"].values())
    assert counted == trainer.learner.updates
    assert set(records[-1]["task_losses"]) == set(tasks)
    assert all(np.isfinite(s["td_loss"]) and s["grad_norm"] >= 0 for s in records[-1]["task_losses"].values())


def test_mcrr_runs_the_contrastive_update():
    from mcrr_core.learn.trainer import Trainer as T

    trainer = T(tiny_config("mcrr", steps=600), "/nonexistent-unused", log=quiet)
    trainer.prepare_task_representations()
    slot = trainer.tasks[0]
    slot.collector.collect(trainer.model, trainer.task_rep(0), 1.0, 8, slot.buffer)
    batch = slot.buffer.batch(np.arange(4))
    w_before = trainer.model.role.W.detach().clone()
    key_before = [p.clone() for p in trainer.model.role.key_encoder.parameters()]
    trainer.learner.updates = 1  # the next update is a multiple of role_interval = 2
    stats = trainer.learner.update(batch, slot.slot_entity, trainer.task_rep(0))
    assert "role_loss" in stats and np.isfinite(stats["role_loss"])
    assert not torch.equal(w_before, trainer.model.role.W)
    assert any(not torch.equal(a, b) for a, b in zip(key_before, trainer.model.role.key_encoder.parameters()))


@pytest.mark.parametrize("task_gradients", ["shared", "own_adam", "balanced"])
def test_resume_equals_an_uninterrupted_run(tmp_path, task_gradients):
    cfg = tiny_config("mcrr", steps=1200, task_gradients=task_gradients)
    straight = Trainer(cfg, tmp_path / "a", log=quiet)
    straight.train()
    paused = Trainer(copy.deepcopy(cfg), tmp_path / "b", log=quiet)
    paused.train(stop_after_iterations=3)
    resumed = Trainer.resume(tmp_path / "b", log=quiet)
    assert resumed.iterations == 3
    resumed.train()
    assert resumed.env_steps == straight.env_steps
    for (k, a), (_, b) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    assert straight.last_eval == resumed.last_eval
    history = load_trained(tmp_path / "b" / "model").checkpoint.provenance["history"]
    assert [(h["from_env_steps"], h["to_env_steps"]) for h in history] == [
        (0, history[0]["to_env_steps"]),
        (history[0]["to_env_steps"], resumed.env_steps),
    ]
    assert 0 < history[0]["to_env_steps"] < resumed.env_steps
    assert all("git_commit" in h and h["command"] for h in history)


def test_own_adam_keeps_each_tasks_moments_apart():
    """train.task_gradients = "own_adam": an update on one task moves the shared weights but
    only that task's Adam moments; "shared" has one Adam for all tasks."""
    for task_gradients, n_optimizers in (("shared", 1), ("own_adam", 2)):
        trainer = Trainer(
            tiny_config("mattar", steps=600, task_gradients=task_gradients), "/nonexistent-unused", log=quiet
        )
        trainer.prepare_task_representations()
        learner = trainer.learner
        assert len(learner.optimizers) == n_optimizers
        slot = trainer.tasks[1]
        slot.collector.collect(trainer.model, trainer.task_rep(1), 1.0, 4, slot.buffer)
        before = [p.detach().clone() for p in learner.td_params]
        learner.update(slot.buffer.batch(np.arange(4)), slot.slot_entity, trainer.task_rep(1), task=1)
        assert any(not torch.equal(a, p) for a, p in zip(before, learner.td_params))
        stepped = learner.optimizer_of(1)
        assert all(float(stepped.state[p]["step"]) == 1 for p in learner.td_params if p.grad is not None)
        if task_gradients == "own_adam":
            assert learner.optimizer_of(0) is not stepped and not learner.optimizer_of(0).state
        else:
            assert learner.optimizer_of(0) is stepped


def test_balanced_gradients_follow_the_running_norms_by_hand():
    """train.task_gradients = "balanced": task k's gradient is scaled by sqrt(mean_j n_j / n_k),
    n_j the bias-corrected running mean of task j's squared gradient norm."""
    from mcrr_core.learn.config import ModelSection, TrainSection, VariantFlags
    from mcrr_core.learn.learner import Learner
    from mcrr_core.learn.model import MCRRModel

    model = MCRRModel(ModelSection(hidden=8, heads=2, role_dim=4, task_dim=2, mixer_embed=4), VariantFlags.of("mattar"))
    learner = Learner(model, TrainSection(task_gradients="balanced"), n_tasks=2)

    def set_gradient(norm):  # a gradient of the given norm, all in the first parameter
        for p in learner.td_params:
            p.grad = torch.zeros_like(p)
        first = learner.td_params[0].grad.view(-1)
        first[0] = norm
        return first

    g = set_gradient(3.0)
    assert learner.balance_task_gradient(0) == pytest.approx(1.0) and float(g[0]) == pytest.approx(3.0)
    g = set_gradient(1.0)  # n_0 = 9, n_1 = 1 (one update each: the correction undoes 1 - beta)
    assert learner.balance_task_gradient(1) == pytest.approx(5.0**0.5)
    assert float(g[0]) == pytest.approx(5.0**0.5)
    g = set_gradient(2.0)  # n_0 = (0.99 * 0.01 * 9 + 0.01 * 4) / (1 - 0.99^2), n_1 = 1
    n0 = (0.99 * 0.01 * 9 + 0.01 * 4) / (1 - 0.99**2)
    assert learner.balance_task_gradient(0) == pytest.approx(((n0 + 1) / 2 / n0) ** 0.5)
    assert learner.balance_state()["task_grad_updates"] == [2, 1]


def test_the_retired_optimizer_per_task_field_still_loads():
    raw = tiny_config("mattar").to_dict()
    del raw["train"]["task_gradients"]
    raw["train"]["optimizer_per_task"] = True
    assert config_from_dict(raw).train.task_gradients == "own_adam"
    raw["train"]["optimizer_per_task"] = False
    assert config_from_dict(raw).train.task_gradients == "shared"
    raw["train"]["optimizer_per_task"] = "yes"
    with pytest.raises(ValueError, match="optimizer_per_task|task_gradients"):
        config_from_dict(raw)
    del raw["train"]["optimizer_per_task"]
    raw["train"]["task_gradients"] = "normalised"
    with pytest.raises(ValueError, match="train.task_gradients: expected one of shared, own_adam, balanced"):
        config_from_dict(raw)


def test_model_checkpoint_round_trip_is_exact(tmp_path):
    trainer = Trainer(tiny_config("mcrr", steps=400), tmp_path, log=quiet)
    path = trainer.train()
    loaded = load_trained(path)
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(v, loaded.model.state_dict()[k]), k
    assert torch.equal(loaded.task_rep("3m"), trainer.task_reps[0])
    prov = loaded.checkpoint.provenance
    assert prov["steps"]["env_steps"] == trainer.env_steps and prov["cpu_time_s"] > 0


def test_td_loss_falls_against_a_fixed_target(tmp_path):
    cfg = tiny_config("mcrr", tasks=("3m",), steps=2500, target_update_episodes=10**9, batch_episodes=16, lr=2e-3)
    trainer = Trainer(cfg, tmp_path, log=quiet)
    trainer.prepare_task_representations()
    slot = trainer.tasks[0]
    slot.collector.collect(None, None, 1.0, 32, slot.buffer)
    held = slot.buffer.batch(np.arange(32))

    def td_on_held():  # the TD loss of the held batch under the current weights (no step)
        return trainer.learner.td_gradient(held, slot.slot_entity, trainer.task_rep(0))[0]["td_loss"]

    before = td_on_held()
    trainer.train()
    after = td_on_held()
    assert after < 0.75 * before, (before, after)


def test_bad_checkpoints_fail_with_one_clear_line(tmp_path):
    trainer = Trainer(tiny_config("mcrr", steps=300), tmp_path / "run", log=quiet)
    good = trainer.train()
    # damaged weights
    bad = tmp_path / "damaged"
    shutil.copytree(good, bad)
    data = bytearray((bad / "weights.safetensors").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (bad / "weights.safetensors").write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match="weights.safetensors") as e:
        load_trained(bad)
    assert "\n" not in str(e.value)
    # truncated
    (bad / "weights.safetensors").write_bytes(bytes(data[:100]))
    with pytest.raises(ckpt.CheckpointError, match="weights.safetensors"):
        load_trained(bad)
    # foreign directory
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "model.pt").write_bytes(b"\x80\x04not ours")
    with pytest.raises(ckpt.CheckpointError, match="not an mcrr checkpoint"):
        load_trained(foreign)
    # version mismatch
    vm = tmp_path / "version"
    shutil.copytree(good, vm)
    manifest = json.loads((vm / "manifest.json").read_text())
    manifest["format_version"] = 99
    (vm / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ckpt.CheckpointError, match="99"):
        load_trained(vm)
    # a task outside the checkpoint's series, and an unseen task never fitted
    loaded = load_trained(good)
    with pytest.raises(MapError, match="outside checkpoint .* series M"):
        loaded.task_rep("2s3z")
    with pytest.raises(ValueError, match="run `mcrr transfer"):
        loaded.task_rep("8m")


def test_transfer_stores_simplex_weights(tmp_path):
    from mcrr_core.learn.transfer import transfer_tasks

    trainer = Trainer(tiny_config("mcrr", steps=300), tmp_path, log=quiet)
    path = trainer.train()
    fitted = transfer_tasks(load_trained(path), ["5m"], log=quiet)
    w = fitted["5m"]["weights"]
    assert set(w) == {"3m", "4m"} and abs(sum(w.values()) - 1) < 1e-5 and min(w.values()) >= 0
    again = load_trained(path)
    assert again.checkpoint.task_reps["5m"]["kind"] == "fitted"
    assert torch.allclose(again.task_rep("5m"), torch.tensor(fitted["5m"]["z"]))


# (text of a config file, the one-line error it must give)
BAD_CONFIGS = [
    ('[train]\nlr = "fast"\n', r"c.toml: train.lr: expected float"),
    ('[run]\nvariant = "maddpg"\n', r"run.variant: expected one of mcrr, no_role, mattar, qmix, refil, updet"),
    ("[train]\ntd_lambda = 1.5\n", r"train.td_lambda: expected a number in \[0, 1\], got 1.5"),
    ("[tarin]\n", r"tarin: unknown field"),
    ("[train]\ntask_repeats = [1, 2]\n", r"train.task_repeats: expected one integer >= 1 per source task \(1\)"),
    ("[train]\ntask_repeats = [0]\n", r"train.task_repeats: expected one integer >= 1 per source task"),
    ('[train]\ntask_repeats = ["2"]\n', r"train.task_repeats: expected a list of int"),
]


@pytest.mark.parametrize("text, error", BAD_CONFIGS)
def test_config_errors_name_the_field(tmp_path, text, error):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=error):
        load_config(f)


def test_config_extends_merges_field_by_field_and_overrides_apply(tmp_path):
    (tmp_path / "base.toml").write_text("[run]\nseed = 3\ntotal_env_steps = 500\n[train]\nlr = 1e-3\n")
    (tmp_path / "child.toml").write_text('extends = "base.toml"\n[run]\nname = "child"\nseed = 4\n')
    cfg = load_config(tmp_path / "child.toml")
    assert (cfg.run.name, cfg.run.seed, cfg.run.total_env_steps, cfg.train.lr) == ("child", 4, 500, 1e-3)
    cfg = load_config(tmp_path / "child.toml", ["run.seed=7", "run.variant=mattar", "train.lr=2e-4"])
    assert (cfg.run.seed, cfg.run.variant, cfg.train.lr, cfg.run.total_env_steps) == (7, "mattar", 2e-4, 500)
    with pytest.raises(ValueError, match=r"train.lr: expected float"):
        load_config(tmp_path / "child.toml", ["train.lr=fast"])
    with pytest.raises(ValueError, match=r"expected SECTION.FIELD=VALUE"):
        load_config(tmp_path / "child.toml", ["lr=1"])
    (tmp_path / "base.toml").write_text('extends = "child.toml"\n')
    with pytest.raises(ValueError, match=r"extends itself"):
        load_config(tmp_path / "child.toml")


def test_train_seed_flag_names_the_run_after_the_seed():
    import argparse

    from mcrr_core.cli import _train_config

    args = argparse.Namespace(config="configs/M-mattar.toml", seed=2, set=["run.total_env_steps=1000"])
    cfg = _train_config(args)
    assert (cfg.run.name, cfg.run.seed, cfg.run.variant, cfg.run.total_env_steps) == ("mattar-M-s2", 2, "mattar", 1000)
    assert cfg.model.hidden == load_config("configs/M.toml").model.hidden


def test_shipped_configs_load():
    from pathlib import Path

    for path in sorted(Path("configs").glob("*.toml")):
        cfg = load_config(path)
        assert cfg.run.source_tasks


def test_task_representation_stage_is_shared_through_the_cache(tmp_path):
    cfg = tiny_config("mcrr", steps=100)
    cfg.task_rep.cache_dir = str(tmp_path / "cache")
    first = Trainer(cfg, tmp_path / "a", log=quiet)
    first.prepare_task_representations()
    lines = []
    other = copy.deepcopy(cfg)
    other.run.variant = "no_role"
    second = Trainer(other, tmp_path / "b", log=lines.append)
    second.prepare_task_representations()
    assert any("reusing" in line for line in lines)
    assert torch.equal(first.task_reps, second.task_reps)
    for k, v in first.forward_model.state_dict().items():
        assert torch.equal(v, second.forward_model.state_dict()[k])


def test_small_resume_restarts_episodes_and_continues(tmp_path):
    cfg = tiny_config("mattar", steps=900, save_buffers=False, resume_exact=False)
    paused = Trainer(cfg, tmp_path, log=quiet)
    paused.train(stop_after_iterations=2)
    c = ckpt.load_checkpoint(tmp_path / "resume")
    assert not c.extra_tensors  # no buffers, no simulator states
    resumed = Trainer.resume(tmp_path, log=quiet)
    assert resumed.iterations == 2 and resumed.learner.updates == paused.learner.updates
    resumed.train()
    assert resumed.env_steps >= 900


def test_sigterm_stops_at_an_iteration_boundary_and_saves(tmp_path):
    import os
    import signal

    cfg = tiny_config("qmix", tasks=("3m",), steps=10**6)
    trainer = Trainer(cfg, tmp_path, log=quiet)
    original = trainer.learner.update

    def update_then_signal(*a, **k):
        out = original(*a, **k)
        if trainer.learner.updates == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    trainer.learner.update = update_then_signal
    trainer.train()
    assert trainer.env_steps < 10**6
    resumed = Trainer.resume(tmp_path, log=quiet)
    assert resumed.learner.updates == trainer.learner.updates
    assert load_trained(tmp_path / "model").checkpoint.provenance["steps"]["env_steps"] == trainer.env_steps


def test_source_tasks_must_belong_to_the_series():
    import pytest as _pytest

    with _pytest.raises(ValueError, match="2s3z belongs to series SZ, not run.series 'M'"):
        config_from_dict({"run": {"series": "M", "source_tasks": ["3m", "2s3z"]}})


def test_length_chunks_split_the_sample_where_padding_is_wasted():
    from mcrr_core.learn.episode_buffer import length_chunks

    lengths = np.array([10, 100, 10, 10, 12])
    # no overhead: the long episode alone, then the rest padded to 12 (cost 100 + 4 * 12)
    groups = length_chunks(lengths, max_chunks=2, overhead=0)
    assert [sorted(g.tolist()) for g in groups] == [[1], [0, 2, 3, 4]]
    # an overhead above the saving (5 * 100 - 148 = 352) keeps one piece
    assert len(length_chunks(lengths, max_chunks=4, overhead=400)) == 1
    # every episode exactly once, whatever the split
    groups = length_chunks(np.random.default_rng(0).integers(1, 150, 32), max_chunks=4, overhead=64)
    assert sorted(np.concatenate(groups).tolist()) == list(range(32))


@pytest.mark.parametrize("td_lambda", [0.0, 0.6])
def test_chunked_update_equals_the_whole_batch_update(td_lambda):
    # TD(lambda) returns run inside each episode, so chunking by length changes nothing either
    cfg = tiny_config("mcrr", tasks=("3m",), batch_episodes=12, td_lambda=td_lambda)
    trainer = Trainer(cfg, "/nonexistent-unused", log=quiet)
    trainer.prepare_task_representations()
    slot = trainer.tasks[0]
    slot.collector.collect(None, None, 1.0, 12, slot.buffer)
    idx = np.arange(12)
    assert len(set(slot.buffer.length[idx].tolist())) > 1  # lengths differ: chunks do too
    chunks = slot.buffer.batches(idx, max_chunks=3, overhead=0)
    assert len(chunks) > 1
    learners = [trainer.learner, copy.deepcopy(trainer.learner)]
    stats = [
        learners[0].update(slot.buffer.batch(idx), slot.slot_entity, trainer.task_rep(0)),
        learners[1].update(chunks, slot.slot_entity, trainer.task_rep(0)),
    ]
    assert "role_loss" not in stats[0]  # update 1, role_interval 2
    assert stats[0]["td_loss"] == pytest.approx(stats[1]["td_loss"], rel=1e-5)
    assert stats[0]["grad_norm"] == pytest.approx(stats[1]["grad_norm"], rel=1e-4)
    for (k, a), (_, b) in zip(learners[0].model.state_dict().items(), learners[1].model.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=k)


def test_transfer_unseen_fits_every_other_task_of_the_series(tmp_path, capsys):
    from mcrr_core.cli import main
    from mcrr_core.env.maps import maps_of_series

    path = Trainer(tiny_config("mcrr", steps=300), tmp_path, log=quiet).train()
    assert main(["transfer", str(path), "--unseen"]) == 0
    loaded = load_trained(path)
    unseen = [m.name for m in maps_of_series("M") if m.name not in ("3m", "4m")]
    assert all(loaded.has_task_rep(t) for t in unseen)
    assert f"{unseen[-1]}: w = " in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--unseen"):
        main(["transfer", str(path)])


def test_transfer_from_one_source_task_is_the_source_representation(tmp_path):
    from mcrr_core.learn.transfer import transfer_tasks

    path = Trainer(tiny_config("mcrr", ("3m",), steps=200), tmp_path, log=quiet).train()
    lines = []
    fitted = transfer_tasks(load_trained(path), ["5m"], log=lines.append)
    assert fitted["5m"]["weights"] == {"3m": 1.0} and fitted["5m"]["fit_loss"] is None
    assert torch.allclose(load_trained(path).task_rep("5m"), load_trained(path).task_rep("3m"))
    assert not any("collecting" in line for line in lines)


def test_until_pauses_at_a_step_budget_and_the_run_continues(tmp_path):
    lines = []
    trainer = Trainer(tiny_config("mattar", steps=900), tmp_path, log=lines.append)
    trainer.train(until_env_steps=300)
    assert 300 <= trainer.env_steps < 900 and trainer.stopped_by == "--until 300"
    progress = [line for line in lines if "ETA" in line]
    assert progress and all("/900 (--until 300) |" in line for line in progress)  # the ETA counts to the pause
    assert (tmp_path / "model" / "weights.safetensors").exists()
    again = Trainer.resume(tmp_path, log=quiet)
    assert again.env_steps == trainer.env_steps
    again.train()
    assert again.env_steps >= 900 and again.stopped_by is None


def test_resume_with_a_larger_total_trains_a_finished_run_further(tmp_path):
    from mcrr_core.cli import main

    Trainer(tiny_config("mattar", steps=300), tmp_path, log=quiet).train()
    with pytest.raises(
        ValueError, match=r"--total 200: expected more env steps than the \d+ that .*resume already has"
    ):
        Trainer.resume(tmp_path, log=quiet, total_env_steps=200)
    with pytest.raises(SystemExit, match="--total: only with --resume"):
        main(["train", "--config", "configs/smoke.toml", "--total", "1000", "--out", str(tmp_path / "new")])
    again = Trainer.resume(tmp_path, log=quiet, total_env_steps=700)
    before = again.env_steps
    again.train()
    assert before < 700 <= again.env_steps
    saved = ckpt.load_checkpoint(tmp_path / "model")
    assert saved.config["train_config"]["run"]["total_env_steps"] == 700


def test_best_keeps_the_weights_of_the_best_evaluation_and_warns_after_a_collapse(tmp_path):
    lines = []
    trainer = Trainer(tiny_config("mattar", steps=300), tmp_path, log=lines.append)
    rates = iter([0.25, 0.75, 0.25])  # greedy win rate of both tasks, per evaluation

    def scripted_evaluation():
        rate = next(rates)
        return {t: {"win_rate": rate, "return": 0.0, "length": 1.0, "episodes": 4} for t in ("3m", "4m")}

    trainer.evaluate = scripted_evaluation
    saved = []
    for step in (100, 200, 300):
        with torch.no_grad():  # different weights at each evaluation
            for p in trainer.model.parameters():
                p.add_(0.01 * step)
        trainer.env_steps = step
        trainer.record_evaluation()
        saved.append({k: v.clone() for k, v in trainer.model.state_dict().items()})
    best = load_trained(tmp_path / "best")
    assert best.checkpoint.provenance["best"]["env_steps"] == 200
    assert best.checkpoint.provenance["best"]["mean_win_rate"] == 0.75
    assert best.name == f"{tmp_path.name}/best"
    for k, v in best.model.state_dict().items():
        assert torch.equal(v, saved[1][k])
    trainer.print_progress(1.0, 1.0, 300)
    assert "WARNING: greedy mean 0.25 is below half of the best 0.75 at step 200" in lines[-1]
    trainer.save_resume()
    assert Trainer.resume(tmp_path, log=quiet).best == {"mean_win_rate": 0.75, "env_steps": 200}


def test_time_out_terminal_flag_reaches_the_learners_targets():
    cfg = tiny_config("qmix", tasks=("3m",), time_out_terminal=True)
    trainer = Trainer(cfg, "/nonexistent-unused", log=quiet)
    slot = trainer.tasks[0]
    slot.collector.collect(None, None, 1.0, 16, slot.buffer)
    last = torch.from_numpy(slot.buffer.length[:16] - 1)
    slot.buffer.terminated[np.arange(0, 16, 2), last[::2].numpy()] = False  # as if these had timed out
    batch = slot.buffer.batch(np.arange(16))
    timed_out = batch.terminated[torch.arange(16), last] == 0
    assert timed_out.sum() >= 8
    online = trainer.model.agent_sequence(batch.obs, slot.slot_entity, None).q
    ended = trainer.learner.td_targets(batch, online, slot.slot_entity, None)
    trainer.learner.cfg.time_out_terminal = False
    bootstrapped = trainer.learner.td_targets(batch, online, slot.slot_entity, None)
    rows = torch.arange(16)[timed_out]
    r_last = batch.reward[rows, last[rows]]
    assert torch.equal(ended[rows, last[rows]], r_last)  # nothing past the time-out
    assert not torch.equal(bootstrapped[rows, last[rows]], r_last)


def test_action_kinds_follow_the_action_layout():
    from mcrr_core.env.layout import MOVE_E, MOVE_N, MOVE_W, N_BASIC_ACTIONS, NOOP, STOP
    from mcrr_core.learn.collector import ACTION_KINDS, action_kind

    actions = np.array([NOOP, STOP, MOVE_N, MOVE_E, MOVE_W, N_BASIC_ACTIONS, N_BASIC_ACTIONS + 7])
    assert [ACTION_KINDS[k] for k in action_kind(actions)] == [
        "stop",
        "stop",
        "move",
        "move",
        "move",
        "target",
        "target",
    ]


def test_task_repeats_give_each_task_its_share_of_a_round(tmp_path):
    """A round runs task_repeats[k] iterations (collect episodes_per_iteration, one update) of task k."""
    trainer = Trainer(tiny_config("mattar", task_repeats=[1, 3]), tmp_path, log=quiet)
    trainer.train(stop_after_iterations=1)
    per_iteration = trainer.cfg.train.episodes_per_iteration
    assert [len(s.recent_wins) for s in trainer.tasks] == [1, 3]
    assert trainer.episodes == 4 * per_iteration and trainer.learner.updates == 4
    resumed = Trainer.resume(tmp_path, log=quiet)
    assert resumed.task_repeats == [1, 3]


def test_greedy_evaluation_discounts_the_return_it_sets_against_the_value(untrained_3m):
    """discounted_return = mean of sum_t gamma^t r_t: gamma = 1 gives the plain return, a
    smaller gamma less (rewards are >= 0, and random play deals damage, so they are > 0 here);
    q_tot_start is the mixer's value of the first step's greedy actions."""
    from mcrr_core.env.combat_env import CombatEnv
    from mcrr_core.learn.collector import evaluate_greedy, obs_tensors

    loaded = load_trained(untrained_3m)
    model, z = loaded.model, loaded.task_rep("3m")
    play = lambda gamma: evaluate_greedy(
        model, CombatEnv("3m", batch_size=6, seed=4), z, gamma=gamma, epsilon=1.0, seed=2
    )
    plain = play(1.0)
    assert plain["return"] > 0 and plain["discounted_return"] == pytest.approx(plain["return"], abs=1e-3)
    discounted = play(0.9)
    assert discounted["return"] == plain["return"] and discounted["discounted_return"] < 0.9 * plain["return"]
    env = CombatEnv("3m", batch_size=6, seed=4)
    obs = obs_tensors(env.reset())
    with torch.no_grad():
        out = model.agent_step(obs, torch.from_numpy(env.slot_entity), z, None)
        q_chosen = out.q.masked_fill(~obs["avail_actions"], -torch.inf).max(-1).values
        q_tot = model.mix(q_chosen, obs, out.role)[0]
    greedy = evaluate_greedy(model, CombatEnv("3m", batch_size=6, seed=4), z)
    assert greedy["q_tot_start"] == pytest.approx(float(q_tot.mean()), abs=1e-3)


def test_greedy_evaluation_counts_time_outs(tmp_path, untrained_3m):
    """An episode ends by time-out when the map's step limit comes before either side is out:
    3 marines a side cannot kill a 45-hp marine in 2 steps, so every episode times out; on 3m
    (limit 60) the built-in AI ends every episode of random play well before the limit."""
    from mcrr_core.env.combat_env import CombatEnv
    from mcrr_core.learn.collector import evaluate_greedy

    loaded = load_trained(untrained_3m)
    model, z = loaded.model, loaded.task_rep("3m")
    (tmp_path / "short.toml").write_text(
        "[maps.3m_short]\nallies = { marine = 3 }\nenemies = { marine = 3 }\nlimit = 2\n"
    )
    short = evaluate_greedy(model, CombatEnv(f"{tmp_path / 'short.toml'}:3m_short", batch_size=5, seed=1), z)
    assert (short["time_out_rate"], short["win_rate"], short["length"]) == (1.0, 0.0, 2.0)
    full = evaluate_greedy(model, CombatEnv("3m", batch_size=5, seed=1), z, epsilon=1.0, seed=1)
    assert full["time_out_rate"] == 0.0 and full["length"] < 60


def test_evaluation_with_epsilon_one_ignores_the_q_values(capsys, untrained_3m):
    """epsilon = 1 draws every action at random from the seed: two different networks then play
    the same episodes; epsilon = 0 is the greedy default and plays the network's own choices."""
    from mcrr_core.env.combat_env import CombatEnv
    from mcrr_core.learn.collector import evaluate_greedy

    loaded = load_trained(untrained_3m)
    model, z = loaded.model, loaded.task_rep("3m")
    other = copy.deepcopy(model)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(torch.randn_like(p))
    play = lambda m, eps: evaluate_greedy(m, CombatEnv("3m", batch_size=8, seed=2), z, epsilon=eps, seed=5)
    random_a, random_b = play(model, 1.0), play(other, 1.0)
    for key in ("win_rate", "return", "length", "action_share"):
        assert random_a[key] == random_b[key]
    assert random_a["q_tot_start"] != random_b["q_tot_start"]  # the values still differ
    greedy = play(model, 0.0)
    assert greedy == evaluate_greedy(model, CombatEnv("3m", batch_size=8, seed=2), z)
    assert greedy["action_share"] != random_a["action_share"]  # its own actions, not the draws
    from mcrr_core.cli import main

    with pytest.raises(SystemExit):
        main(["evaluate", str(untrained_3m), "--task", "3m", "--epsilon", "1.5"])
    assert "--epsilon: expected a number from 0 to 1, got '1.5'" in capsys.readouterr().err


def test_values_above_the_largest_episode_return_are_flagged():
    """No episode returns more than the bound (20), so a first-step Q_tot above 1.1 x 20 is a
    diverging value; 21 is inside the margin that shield regeneration and healing need, and
    records written before evaluations carried the bound are not judged."""
    from mcrr_core.learn.evaluation import values_above_bound
    from mcrr_core.learn.progress import value_warning

    results = {
        "5m": {"q_tot_start": 23.4, "return_bound": 20.0},
        "8m_vs_9m": {"q_tot_start": 21.0, "return_bound": 20.0},
        "10m_vs_11m": {"q_tot_start": 99.0},
    }
    assert values_above_bound(results) == {"5m": 23.4}
    trainer = Trainer(tiny_config("mcrr", steps=600), "/nonexistent-unused", log=quiet)
    assert value_warning(trainer) == ""
    trainer.last_eval = results
    assert value_warning(trainer) == (
        " | WARNING: Q_tot of the first step (5m 23.4) is above 1.1 x the largest episode return 20: values diverging"
    )


def test_evaluate_flags_diverged_values_and_not_healthy_ones(capsys, diverged_5m, healthy_5m):
    """A checkpoint whose values sit far above any return (the mixer's V(s) planted 50 higher,
    as in a run whose values diverged) is flagged by `mcrr evaluate`; the same weights without
    the offset are not."""
    from mcrr_core.cli import main

    flag = "the values have diverged"
    assert main(["evaluate", str(diverged_5m), "--task", "5m", "--episodes", "4"]) == 0
    assert flag in capsys.readouterr().out
    assert main(["evaluate", str(healthy_5m), "--task", "5m", "--episodes", "4"]) == 0
    assert flag not in capsys.readouterr().out
