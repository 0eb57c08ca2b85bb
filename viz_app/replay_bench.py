"""`mcrr bench replay`: time to replay one episode and write it (trace + .rrd), per 100 steps.

For each map: an untrained checkpoint of that map (random weights: speed does not depend on
training), one warm-up episode (numba compilation, torch and Rerun start-up; reported as
first_episode_s), then `--repeats` timed episodes at epsilon 0 (same seed, so the same episode).
The replay's own time is split by wrapping, for the duration of the benchmark, the runner's
`save_trace` (trace write: safetensors encode + atomic write + fsync) and `EpisodeRecorder.build`
(trace build: stacking + per-step k-means with Hungarian matching + silhouettes; it runs for
the final trace and for every live "running" rewrite, every `live_every` steps):
    policy_env   = replay total - trace build - trace write   (network forward + simulator)
    rrd_write    = the Rerun sink on the finished trace + close (all columns, flushed to disk)
Medians over the repeats, in seconds per 100 environment steps.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

DEFAULT_MAPS = ("2s3z", "10m_vs_11m")


def add_arguments(parser) -> None:
    parser.add_argument("--map", action="append", help=f"map name (repeatable); default {', '.join(DEFAULT_MAPS)}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epsilon", type=float, default=0.0)
    parser.add_argument("--repeats", type=int, default=3, help="timed episodes per map (median reported)")
    parser.add_argument(
        "--live-every", type=int, default=25, help="the runner's live trace rewrite period (its default 25; 0 = off)"
    )
    parser.add_argument("--variant", default="mcrr", help="variant of the untrained checkpoint")
    parser.add_argument("--threads", type=int, default=1, help="torch threads during the replay")
    parser.add_argument("--keep", help="keep the checkpoints, traces and .rrd files under this folder")


@contextmanager
def _timed_runner():
    """Wrap runner.save_trace and EpisodeRecorder.build to accumulate their wall time."""
    from mcrr_core.replay import runner

    spent = {"build": 0.0, "write": 0.0}
    save_trace, build = runner.save_trace, runner.EpisodeRecorder.build

    def timed_save(*a, **k):
        t = time.perf_counter()
        try:
            return save_trace(*a, **k)
        finally:
            spent["write"] += time.perf_counter() - t

    def timed_build(self, *a, **k):
        t = time.perf_counter()
        try:
            return build(self, *a, **k)
        finally:
            spent["build"] += time.perf_counter() - t

    runner.save_trace, runner.EpisodeRecorder.build = timed_save, timed_build
    try:
        yield spent
    finally:
        runner.save_trace, runner.EpisodeRecorder.build = save_trace, build


def bench_replay_map(
    map_name: str,
    root: Path,
    seed: int = 0,
    epsilon: float = 0.0,
    repeats: int = 3,
    live_every: int = 25,
    variant: str = "mcrr",
    threads: int = 1,
) -> dict:
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.learn.loading import load_trained
    from mcrr_core.replay.runner import replay_checkpoint

    from .rerun_stream import make_rerun_sink

    ck = save_untrained_checkpoint(root / f"untrained-{map_name}", variant, (map_name,), seed)
    loaded = load_trained(ck)
    # after the checkpoint: Trainer.__init__ sets torch's process-wide thread count to
    # cfg.run.threads (2), which made this replay ~10x slower on a busy 2-core machine
    torch.set_num_threads(threads)
    quiet = lambda *_: None  # noqa: E731

    def one(k: int) -> dict:
        out = root / f"{map_name}-run{k}"
        with _timed_runner() as spent:
            t0 = time.perf_counter()
            traces = replay_checkpoint(
                loaded,
                map_name,
                episodes=1,
                seed=seed,
                epsilon=epsilon,
                out_dir=out,
                live_every=live_every,
                fit_missing=False,
                log=quiet,
            )
            t1 = time.perf_counter()
        rrd = out / "replay.rrd"
        t2 = time.perf_counter()
        sink, close = make_rerun_sink(rrd=str(rrd))
        sink(traces[0])
        close()
        t3 = time.perf_counter()
        trace = traces[0]
        return {
            "steps": trace.n_steps,
            "replay": t1 - t0,
            "build": spent["build"],
            "write": spent["write"],
            "rrd": t3 - t2,
            "rrd_bytes": rrd.stat().st_size,
            "trace_bytes": Path(trace.path).stat().st_size,
        }

    t = time.perf_counter()
    one(0)  # warm-up: JIT, first imports, first recording
    first = time.perf_counter() - t
    runs = [one(k + 1) for k in range(max(1, repeats))]
    steps = runs[0]["steps"]
    per100 = 100.0 / max(steps, 1)

    def med(f):
        return round(statistics.median(f(r) for r in runs) * per100, 4)

    return {
        "bench": "replay",
        "map": map_name,
        "steps": steps,
        "policy_env_s": med(lambda r: r["replay"] - r["build"] - r["write"]),
        "trace_build_s": med(lambda r: r["build"]),
        "trace_write_s": med(lambda r: r["write"]),
        "rrd_write_s": med(lambda r: r["rrd"]),
        "total_s_per_100": med(lambda r: r["replay"] + r["rrd"]),
        "trace_kb": round(runs[0]["trace_bytes"] / 1024, 1),
        "rrd_kb": round(runs[0]["rrd_bytes"] / 1024, 1),
        "first_episode_s": round(first, 2),
        "live_every": live_every,
        "threads": threads,
        "repeats": len(runs),
    }


def run(args) -> list[dict]:
    maps = getattr(args, "map", None) or list(DEFAULT_MAPS)
    kwargs = dict(
        seed=getattr(args, "seed", 0),
        epsilon=getattr(args, "epsilon", 0.0),
        repeats=getattr(args, "repeats", 3),
        live_every=getattr(args, "live_every", 25),
        variant=getattr(args, "variant", "mcrr"),
        threads=getattr(args, "threads", 1),
    )
    keep = getattr(args, "keep", None)
    if keep:
        root = Path(keep)
        root.mkdir(parents=True, exist_ok=True)
        return [bench_replay_map(m, root, **kwargs) for m in maps]
    with tempfile.TemporaryDirectory(prefix="mcrr-bench-replay-") as tmp:
        return [bench_replay_map(m, Path(tmp), **kwargs) for m in maps]
