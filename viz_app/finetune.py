"""`mcrr finetune CKPT --task T`: the paper's Figure 2 on one unseen task. Two runs of the same
network and settings on T, one starting from the multi-task weights and T's fitted task
representation ("role-aided initialisation"), one from scratch; their greedy win-rate curves
are written as JSON, CSV, an interactive plot (HTML) and a static one (SVG)."""
from __future__ import annotations

import copy
import csv
import json
from pathlib import Path


def add_arguments(p) -> None:
    p.add_argument("checkpoint", help="multi-task checkpoint (its variant and network sizes are reused)")
    p.add_argument("--task", required=True, help="unseen task to fine-tune on")
    p.add_argument("--steps", type=int, default=200_000, help="env steps per arm")
    p.add_argument("--eval-interval", type=int, default=10_000)
    p.add_argument("--out", help="output folder (default runs/finetune-<checkpoint>-<task>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init-epsilon", type=float, default=None,
                   help="exploration of the initialised arm: constant epsilon (default: the "
                        "config's eps_end; it already has a policy, and annealing from 1.0 "
                        "overwrites it with random-play data). The scratch arm keeps the schedule.")


def curves_of(run_dir: Path, task: str) -> list[tuple[int, float]]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return [(r["env_steps"], r["eval"][task]["win_rate"]) for r in rows]


def plot(curves: dict[str, list[tuple[int, float]]], task: str, path: Path) -> None:
    import plotly.graph_objects as go
    fig = go.Figure()
    for name, points in curves.items():
        fig.add_trace(go.Scatter(x=[s for s, _ in points], y=[w for _, w in points], mode="lines+markers", name=name))
    fig.update_layout(title=f"Fine-tuning on {task}: role-aided initialisation vs from scratch",
                      xaxis_title="env steps", yaxis_title="greedy win rate", yaxis_range=[-0.02, 1.02],
                      template="plotly_white")
    fig.write_html(str(path), include_plotlyjs=True)
    from .svg_chart import line_chart_svg
    path.with_suffix(".svg").write_text(line_chart_svg(
        curves, f"Fine-tuning on {task}: role-aided initialisation vs from scratch",
        "env steps", "greedy win rate"))


def run(args) -> int:
    from mcrr_core.learn.config import config_from_dict
    from mcrr_core.learn.loading import load_trained
    from mcrr_core.learn.trainer import Trainer

    init = load_trained(args.checkpoint)
    init.check_task(args.task)
    out = Path(args.out or f"runs/finetune-{init.name}-{args.task}")
    base = copy.deepcopy(init.cfg.to_dict())
    base["run"].update(source_tasks=[args.task], total_env_steps=args.steps, seed=args.seed, init_from="")
    base["train"].update(eval_interval_steps=args.eval_interval, save_buffers=False)
    init_eps = base["train"].get("eps_end", 0.05) if args.init_epsilon is None else args.init_epsilon
    arms = {"role-aided initialisation": (dict(base["run"], init_from=str(init.path), name="init"),
                                          dict(base["train"], eps_start=init_eps, eps_end=init_eps)),
            "from scratch": (dict(base["run"], name="scratch"), base["train"])}
    curves = {}
    for label, (run_section, train_section) in arms.items():
        cfg = config_from_dict(dict(base, run=run_section, train=train_section))
        run_dir = out / run_section["name"]
        print(f"finetune: {label} on {args.task} for {args.steps:,} steps -> {run_dir}")
        trainer = Trainer(cfg, run_dir)
        trainer.train()
        if trainer.stopped_by:             # interrupted: stop here, not go on to the next arm
            print(f"finetune: stopped by {trainer.stopped_by} during the {label} arm; no curves written")
            return 1
        curves[label] = curves_of(run_dir, args.task)
    (out / "curves.json").write_text(json.dumps({"task": args.task, "checkpoint": str(init.path),
                                                 "init_epsilon": init_eps, "curves": curves}))
    with open(out / "curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["arm", "env_steps", "win_rate"])
        for label, points in curves.items():
            w.writerows([label, s, v] for s, v in points)
    plot(curves, args.task, out / "curves.html")
    print(f"curves: {out / 'curves.html'} (and curves.svg, curves.csv, curves.json)")
    return 0
