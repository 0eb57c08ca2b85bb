"""`mcrr demo`: the embedded default. A shipped checkpoint is replayed on one source and one
unseen task of its series, the traces and .rrd files land under recordings/, and the dashboard
starts on 127.0.0.1. No training, no download."""

from __future__ import annotations

import time
from pathlib import Path

# The M run with collisions whose curves climb on every source task (docs/results.md, "M series
# with collisions"); seed 1, the one of its three seeds that wins 5m_vs_6m most often.
DEFAULT_CHECKPOINT = "checkpoints/mcrr-M-collisions-s1"
DEMO_TASKS = {"M": ("5m_vs_6m", "9m_vs_10m"), "SZ": ("2s3z", "1s8z"), "MMM": ("MMM", "MMM0")}


def pick_checkpoint(requested: str | None) -> Path | None:
    if requested:
        return Path(requested)
    root = Path("checkpoints")
    preferred = Path(DEFAULT_CHECKPOINT)
    if (preferred / "manifest.json").exists():
        return preferred
    found = sorted(p.parent for p in root.glob("*/manifest.json"))
    return found[0] if found else None


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", help=f"checkpoint to replay (default {DEFAULT_CHECKPOINT}, else the first shipped)")
    p.add_argument("--recordings", default="recordings")
    from .plugin import add_server_arguments

    add_server_arguments(p)
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--no-serve", action="store_true", help="write the recordings and stop (no dashboard)")


def run(args) -> int:
    from mcrr_core.cli import use_threads
    from mcrr_core.learn.loading import load_trained
    from mcrr_core.replay.runner import replay_checkpoint
    from viz_app.rerun_stream import make_rerun_sink

    use_threads()
    start = time.perf_counter()
    path = pick_checkpoint(args.checkpoint)
    if path is None:
        raise SystemExit(
            "mcrr demo: no checkpoint under checkpoints/; train one with "
            "`mcrr train --config configs/M-collisions.toml` or pass --checkpoint DIR"
        )
    loaded = load_trained(path)
    source, unseen = DEMO_TASKS.get(loaded.series, (loaded.source_tasks[0], None))
    if source not in loaded.source_tasks:
        source = loaded.source_tasks[0]
    if unseen is not None and not loaded.has_task_rep(unseen):
        fitted = [t for t, e in loaded.checkpoint.task_reps.items() if e.get("kind") == "fitted"]
        unseen = fitted[0] if fitted else None
    tasks = [source] + ([unseen] if unseen else [])
    print(
        f"mcrr demo: {loaded.name} ({loaded.cfg.run.variant}, series {loaded.series}, "
        f"trained on {', '.join(loaded.source_tasks)})"
    )
    rrds = []
    for task in tasks:
        out = Path(args.recordings) / f"{loaded.name}-{task}-s0"
        rrd = out / "replay.rrd"
        sink, close = make_rerun_sink(rrd=str(rrd))
        try:
            replay_checkpoint(
                loaded, task, episodes=args.episodes, seed=0, out_dir=out, sinks=[sink], fit_missing=False
            )
        finally:
            close()
        rrds.append(rrd)
    print(f"recordings written in {time.perf_counter() - start:.1f} s:")
    for rrd in rrds:
        print(f"  rerun {rrd}")
    if args.no_serve:
        return 0
    from viz_app.dashboard.app import run_dashboard

    run_dashboard(args.recordings, host=args.host, port=args.port, allow_hosts=args.allow_host)
    return 0
