"""viz_app's extension points for mcrr_core (entry point "mcrr.plugins" -> viz_app.plugin).

Kept light: rerun, torch and the dashboard are imported only when a command runs.
"""
from __future__ import annotations


def rerun_sink_factory(args):
    """REPLAY_SINKS["rerun"]: (sink, close) from args.rrd / args.connect / args.spawn."""
    from .rerun_stream import make_rerun_sink
    return make_rerun_sink(rrd=getattr(args, "rrd", None), connect=getattr(args, "connect", None),
                           spawn=bool(getattr(args, "spawn", False)))


def _add_replay_bench_arguments(parser) -> None:
    from .replay_bench import add_arguments
    add_arguments(parser)


def _run_replay_bench(args) -> list[dict]:
    from .replay_bench import run
    return run(args)


COMMANDS: dict = {}
BENCHMARKS = {"replay": (_add_replay_bench_arguments, _run_replay_bench)}
REPLAY_SINKS = {"rerun": rerun_sink_factory}
