"""Benchmark role profiles: `mcrr roles` on a 3-episode MMM2 replay, and the dashboard's Roles tab.

    mcrr bench roles                              # an untrained checkpoint's 3-episode MMM2 replay, made in a temp dir
    mcrr bench roles --traces recordings/mcrr-MMM-MMM2-s0    # traces you already have

Rows (one per measurement, median of --repeats):
  roles_cli_s            `mcrr roles DIR` in this process: load the traces, profile, print the tables
  roles_cli_json_match_s the same with --json --match
  roles_process_s        `python -m mcrr_core.cli roles DIR` as a new process (includes interpreter start-up
                         and imports: what a user waits for), median of 3
  cli_startup_s          `python -m mcrr_core.cli maps` as a new process, interleaved with the above: the
                         start-up every mcrr command pays
  roles_tab_cold_ms      the Roles tab's callback through Flask's test client (request decoding, callback,
                         JSON encoding), first time for a recording: trace load + profile
  roles_tab_window_ms    the same after a window change (profile of a new window, trace cached)
  roles_tab_recluster_ms the same on the other space, first time (per-step k-means of the whole episode)
Targets: roles_cli_s < 1 s, Roles tab < 300 ms.
"""

from __future__ import annotations

import contextlib
import io
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {
    "roles_cli_s": 1.0,
    "roles_cli_json_match_s": 1.0,
    "roles_tab_cold_ms": 300.0,
    "roles_tab_window_ms": 300.0,
    "roles_tab_recluster_ms": 300.0,
}


def add_arguments(parser) -> None:
    parser.add_argument(
        "--traces",
        help="a folder of traces (default: replay an untrained checkpoint on MMM2, "
        "3 episodes, into a temporary folder)",
    )
    parser.add_argument("--repeats", type=int, default=5)


def _make_traces(root: Path) -> Path:
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.replay.runner import replay_checkpoint

    torch.set_num_threads(1)
    ck = save_untrained_checkpoint(root / "untrained-MMM", source_tasks=("MMM", "MMM2"))
    out = root / "recordings" / "untrained-MMM2"
    replay_checkpoint(ck, "MMM2", episodes=3, seed=0, out_dir=out, log=lambda *_: None)
    return out


def _cli(argv) -> float:
    from mcrr_core.cli import main

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    dt = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"mcrr {' '.join(argv)} exited {rc}")
    return dt


def _tab_times(recordings_root: Path, focus: str, repeats: int) -> dict:
    from viz_app.dashboard import roles_tab
    from viz_app.dashboard.app import create_app
    from viz_app.dashboard_bench import _Client

    c = _Client(create_app(recordings_root))
    base = {
        "focus.value": focus,
        "roles-window.value": "all",
        "roles-width.value": 20,
        "step.value": 0,
        "roles-space.value": "recorded",
        "tabs.value": "roles",
        "version.data": None,
        "proj.data": None,
    }
    out = {"cold": [], "window": [], "recluster": []}
    for _ in range(repeats):
        for cache in (roles_tab._TRACES, roles_tab._LABELS, roles_tab._PROFILES, roles_tab._PLANE):
            cache.items.clear()
        resp, dt = c.call("roles-caption.children", base, changed=["focus.value"])
        cards = resp.get("roles-cards", {}).get("children") or []
        if not cards:
            raise RuntimeError(f"Roles tab answered without cards: {str(resp)[:300]}")
        out["cold"].append(dt)
        _, dt = c.call(
            "roles-caption.children", dict(base, **{"roles-window.value": "late"}), changed=["roles-window.value"]
        )
        out["window"].append(dt)
        _, dt = c.call(
            "roles-caption.children", dict(base, **{"roles-space.value": "embedding"}), changed=["roles-space.value"]
        )
        out["recluster"].append(dt)
    return {k: 1000 * statistics.median(v) for k, v in out.items()}


def _bench(traces: Path, repeats: int) -> list[dict]:
    from mcrr_core.replay.trace import list_traces

    infos = [i for i in list_traces(traces) if i.header]
    steps = sum(int(i.header["n_steps"]) for i in infos)
    task = infos[0].header.get("task") if infos else "?"
    note = f"{len(infos)} episodes of {task}, {steps} steps in all"
    rows = []

    def row(name, value, unit, extra=""):
        target = TARGETS.get(name)
        rows.append(
            {
                "bench": "roles",
                "measurement": name,
                "value": round(value, 4),
                "unit": unit,
                "target": target,
                "ok": None if target is None else bool(value < target),
                "note": (note + (f"; {extra}" if extra else "")),
            }
        )

    _cli(["roles", str(traces)])  # warm-up (imports)
    row("roles_cli_s", statistics.median(_cli(["roles", str(traces)]) for _ in range(repeats)), "s")
    row(
        "roles_cli_json_match_s",
        statistics.median(_cli(["roles", str(traces), "--json", "--match"]) for _ in range(repeats)),
        "s",
    )
    proc = {"roles": [], "maps": []}  # interleaved: mcrr roles and a trivial command (mcrr maps)
    for _ in range(3):
        for name, argv in (("roles", ["roles", str(traces)]), ("maps", ["maps", "--series", "MMM"])):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "mcrr_core.cli", *argv], check=True, stdout=subprocess.DEVNULL)
            proc[name].append(time.perf_counter() - t0)
    row("roles_process_s", statistics.median(proc["roles"]), "s", "new process: interpreter start-up, imports, work")
    row(
        "cli_startup_s", statistics.median(proc["maps"]), "s", "new process running `mcrr maps`: the CLI's own start-up"
    )
    root = traces.parent
    focus = infos[0].path.resolve().relative_to(root.resolve()).as_posix()
    tab = _tab_times(root, focus, repeats)
    row("roles_tab_cold_ms", tab["cold"], "ms", "first view of a recording: load + profile")
    row("roles_tab_window_ms", tab["window"], "ms", "window change")
    row("roles_tab_recluster_ms", tab["recluster"], "ms", "re-cluster on e, first time (k-means per step)")
    return rows


def run(args) -> list[dict]:
    repeats = max(1, int(getattr(args, "repeats", 5)))
    if getattr(args, "traces", None):
        return _bench(Path(args.traces), repeats)
    with tempfile.TemporaryDirectory(prefix="mcrr-bench-roles-") as tmp:
        return _bench(_make_traces(Path(tmp)), repeats)
