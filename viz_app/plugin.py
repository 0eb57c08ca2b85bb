"""viz_app's extension points for mcrr_core (entry point "mcrr.plugins" -> viz_app.plugin).

Kept light: rerun, torch and the dashboard are imported only when a command runs.
"""

from __future__ import annotations


def rerun_sink_factory(args):
    """REPLAY_SINKS["rerun"]: (sink, close) from args.rrd / args.connect / args.spawn."""
    from .rerun_stream import make_rerun_sink

    return make_rerun_sink(
        rrd=getattr(args, "rrd", None),
        connect=getattr(args, "connect", None),
        spawn=bool(getattr(args, "spawn", False)),
    )


def _add_replay_bench_arguments(parser) -> None:
    from .replay_bench import add_arguments

    add_arguments(parser)


def _run_replay_bench(args) -> list[dict]:
    from .replay_bench import run

    return run(args)


def add_server_arguments(p) -> None:
    """--host, --port, --allow-host of a command that serves the dashboard."""
    from .dashboard.server_guard import bind_address, port_number

    p.add_argument(
        "--host",
        type=bind_address,
        default="127.0.0.1",
        help="address to bind (default loopback only; any other prints a warning)",
    )
    p.add_argument("--port", type=port_number, default=8050, help="TCP port, 1-65535 (default 8050)")
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a further name the page may be reached by (Host header), e.g. this machine's "
        "DNS name when --host is not loopback (repeatable)",
    )


def _add_dashboard_arguments(p) -> None:
    p.add_argument("--recordings", default="recordings", help="root folder of the traces it may read")
    add_server_arguments(p)
    p.add_argument(
        "--plotly-js",
        help="the plotly.js bundle to serve: a .js file, or 'dash' for Dash's full one (also "
        "$MCRR_PLOTLY_JS; default: the cartesian partial bundle that `make` fetched into .venv, "
        "else Dash's; docs/dashboard.md)",
    )


def _run_dashboard(args) -> int:
    from .dashboard.app import run_dashboard

    run_dashboard(
        args.recordings,
        host=args.host,
        port=args.port,
        allow_hosts=args.allow_host,
        plotly_js=getattr(args, "plotly_js", None),
    )
    return 0


def _add_demo_arguments(p) -> None:
    from .demo import add_arguments

    add_arguments(p)


def _run_demo(args) -> int:
    from .demo import run

    return run(args)


def _add_dashboard_bench_arguments(parser) -> None:
    parser.add_argument("--steps", type=int, default=150, help="steps of the synthetic 10-agent recording")
    parser.add_argument("--repeats", type=int, default=60, help="step changes to time")
    parser.add_argument("--points", type=int, default=1500, help="points for the UMAP timings")
    parser.add_argument("--no-tsne", action="store_true")
    parser.add_argument("--no-umap", action="store_true")
    parser.add_argument(
        "--soak",
        action="store_true",
        help="instead: Chromium tabs against one server while a replay grows a trace "
        "(errors, p95 callback time, server peak memory)",
    )
    parser.add_argument("--minutes", type=float, default=10.0, help="soak duration (default 10)")
    parser.add_argument("--tabs", type=int, default=4, help="soak: Chromium tabs (default 4)")
    parser.add_argument("--trace", help="soak: write per-tab samples and server memory to this file (JSON lines)")
    parser.add_argument("--browser", action="store_true", help="measure in headless Chromium (Playwright)")
    parser.add_argument("--quick", action="store_true", help="with --browser: the short CI mode")
    parser.add_argument("--plotly-js", help="with --browser: serve this plotly.js bundle")


def _run_dashboard_bench(args) -> list[dict]:
    if args.soak:
        from .dashboard_soak import run_soak

        return run_soak(minutes=args.minutes, tabs=args.tabs, trace_path=args.trace)
    from .dashboard_bench import main

    argv = ["--steps", str(args.steps), "--repeats", str(args.repeats), "--points", str(args.points)]
    argv += ["--no-tsne"] * args.no_tsne + ["--no-umap"] * args.no_umap
    argv += ["--browser"] * args.browser + ["--json"] * bool(getattr(args, "json", False)) + ["--quick"] * args.quick
    argv += ["--plotly-js", args.plotly_js] if args.plotly_js else []
    main(argv)  # prints its own table and JSON lines
    return []


def _add_roles_bench_arguments(parser) -> None:
    from .roles_bench import add_arguments

    add_arguments(parser)


def _run_roles_bench(args) -> list[dict]:
    from .roles_bench import run

    return run(args)


def _add_finetune_arguments(p) -> None:
    from .finetune import add_arguments

    add_arguments(p)


def _run_finetune(args) -> int:
    from .finetune import run

    return run(args)


COMMANDS = {
    "dashboard": ("the role-analysis web app (Dash) over recorded traces", _add_dashboard_arguments, _run_dashboard),
    "finetune": (
        "paper Figure 2: fine-tune on an unseen task from the multi-task weights vs from scratch",
        _add_finetune_arguments,
        _run_finetune,
    ),
    "demo": (
        "the embedded default: shipped checkpoint -> replays (+ .rrd) -> dashboard",
        _add_demo_arguments,
        _run_demo,
    ),
}
BENCHMARKS = {
    "replay": (_add_replay_bench_arguments, _run_replay_bench),
    "dashboard": (_add_dashboard_bench_arguments, _run_dashboard_bench),
    "roles": (_add_roles_bench_arguments, _run_roles_bench),
}


def projections_sink_factory(args):
    """REPLAY_SINKS["projections"]: after each episode is saved, fit args.projections ("pca,tsne")
    over it and write the dashboard's cache files next to the trace."""
    from pathlib import Path

    from mcrr_core.replay.trace import TRACE_SUFFIX

    from .dashboard.projections import METHODS, precompute

    methods = [m.strip() for m in str(args.projections).split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(
            f"mcrr replay --projections: unknown method {', '.join(bad)}; expected a comma list of {', '.join(METHODS)}"
        )
    out = Path(args.out)

    def sink(trace):
        precompute([out / f"episode_{int(trace.header['episode']):03d}{TRACE_SUFFIX}"], methods)

    return sink, (lambda: None)


REPLAY_SINKS = {"rerun": rerun_sink_factory, "projections": projections_sink_factory}
