"""`mcrr finetune CKPT --task T`: the paper's Figure 2 on one unseen task. The two training runs
are `mcrr_core.learn.finetune`; this module adds the command line and the plots of their greedy
win-rate curves, an interactive one (HTML) and a static one (SVG)."""

from __future__ import annotations

from pathlib import Path

from mcrr_core.atomic_io import write_text_atomic


def add_arguments(p) -> None:
    p.add_argument("checkpoint", help="multi-task checkpoint (its variant and network sizes are reused)")
    p.add_argument("--task", required=True, help="unseen task to fine-tune on")
    p.add_argument("--steps", type=int, default=200_000, help="env steps per arm")
    p.add_argument("--eval-interval", type=int, default=10_000)
    p.add_argument("--out", help="output folder (default runs/finetune-<checkpoint>-<task>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--init-epsilon",
        type=float,
        default=None,
        help="exploration of the initialised arm: constant epsilon (default: the "
        "config's eps_end; it already has a policy, and annealing from 1.0 "
        "overwrites it with random-play data). The scratch arm keeps the schedule.",
    )
    from mcrr_core.learn.device import add_device_argument

    add_device_argument(p)


def plot(curves: dict[str, list[tuple[int, float]]], task: str, path: Path) -> None:
    import plotly.graph_objects as go

    fig = go.Figure()
    for name, points in curves.items():
        fig.add_trace(go.Scatter(x=[s for s, _ in points], y=[w for _, w in points], mode="lines+markers", name=name))
    fig.update_layout(
        title=f"Fine-tuning on {task}: role-aided initialisation vs from scratch",
        xaxis_title="env steps",
        yaxis_title="greedy win rate",
        yaxis_range=[-0.02, 1.02],
        template="plotly_white",
    )
    write_text_atomic(path, fig.to_html(include_plotlyjs=True))
    from .svg_chart import line_chart_svg

    write_text_atomic(
        path.with_suffix(".svg"),
        line_chart_svg(
            curves, f"Fine-tuning on {task}: role-aided initialisation vs from scratch", "env steps", "greedy win rate"
        ),
    )


def run(args) -> int:
    from mcrr_core.learn.device import device_of
    from mcrr_core.learn.finetune import default_out, finetune

    out = Path(args.out) if args.out else default_out(args.checkpoint, args.task)
    written = finetune(
        args.checkpoint,
        args.task,
        out,
        steps=args.steps,
        eval_interval=args.eval_interval,
        seed=args.seed,
        init_epsilon=args.init_epsilon,
        device=device_of(args),
    )
    if written is None:
        return 1
    plot(written["curves"], args.task, out / "curves.html")
    print(f"curves: {out / 'curves.html'} (and curves.svg, curves.csv, curves.json)")
    return 0
