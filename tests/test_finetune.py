"""`mcrr finetune` runs both arms on an unseen task and writes the curves."""

import csv
import json

from mcrr_core.cli import main
from mcrr_core.learn.fresh import save_untrained_checkpoint


def test_finetune_writes_both_curves(tmp_path):
    ckpt = save_untrained_checkpoint(
        tmp_path / "fresh", source_tasks=("3m", "4m"), hidden=16, heads=2, role_dim=8, task_dim=4, mixer_embed=8
    )
    cfg_path = ckpt / "config.json"
    # shrink the run settings stored in the checkpoint so both arms take seconds
    import mcrr_core.checkpoint as ck

    c = ck.load_checkpoint(ckpt)
    c.config["train_config"]["train"].update(
        envs_per_task=4, episodes_per_iteration=4, batch_episodes=4, buffer_episodes=32, eval_episodes=4
    )
    c.config["train_config"]["task_rep"].update(
        explore_steps=200, explainer_iterations=2, explainer_batch=16, transfer_steps=200, transfer_iterations=2
    )
    c.config["train_config"]["run"]["threads"] = 1
    ck.save_checkpoint(ckpt, config=c.config, weights=c.weights, task_reps=c.task_reps, provenance=c.provenance)
    assert cfg_path.exists()
    out = tmp_path / "ft"
    assert (
        main(["finetune", str(ckpt), "--task", "5m", "--steps", "600", "--eval-interval", "300", "--out", str(out)])
        == 0
    )
    written = json.loads((out / "curves.json").read_text())
    curves = written["curves"]
    from mcrr_core.learn.loading import load_trained

    arm_train = {arm: load_trained(out / arm / "model").cfg.train for arm in ("init", "scratch")}
    assert written["init_epsilon"] == arm_train["init"].eps_start == arm_train["init"].eps_end == 0.05
    assert arm_train["scratch"].eps_start == 1.0
    assert set(curves) == {"role-aided initialisation", "from scratch"}
    assert all(len(points) >= 2 for points in curves.values())
    assert (out / "curves.html").stat().st_size > 10_000
    import xml.etree.ElementTree as ET

    svg = ET.parse(out / "curves.svg").getroot()  # well-formed, one line per arm
    lines = svg.findall("{http://www.w3.org/2000/svg}polyline")
    assert [len(p.get("points").split()) for p in lines] == [len(p) for p in curves.values()]
    with open(out / "curves.csv") as f:
        assert len(list(csv.DictReader(f))) == sum(len(p) for p in curves.values())
