"""Benchmark the dashboard's server side: per-step tables, first render, t-SNE / UMAP fits.

    mcrr bench dashboard [--steps 150] [--repeats 60] [--points 1500] [--no-tsne] [--no-umap]
    mcrr bench dashboard --browser [--json] [--quick]     # in Chromium: viz_app/dashboard_browser_bench.py
    python -m viz_app.dashboard_bench ...

Input: the synthetic recordings of viz_app/synthetic_traces.py (a 10-agent MMM battle, 150 steps,
3 role clusters), written to a temporary folder. Times are measured through Flask's test client
posting to `/_dash-update-component` exactly what the browser posts, so they include Dash's
request decoding, the callback and the JSON encoding of the figures; the browser's own drawing
is not included. A step change itself costs the server nothing (the page draws it from the
episode's per-step tables, viz_app/dashboard/step_data.py); `step_tables_ms` is the server time
of those tables, sent when the recording, projection, colouring or inspected agent change.
Prints a table, then one JSON line per measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {"step_tables_ms": 300.0, "first_render_pca_ms": 2000.0, "first_render_tsne_ms": 2000.0}


def _fixtures():
    from viz_app import synthetic_traces

    return synthetic_traces


class _Client:
    """Posts callback requests the way dash-renderer does."""

    def __init__(self, app):
        self.app = app
        self.http = app.server.test_client()
        self.keys = list(app.callback_map)

    def key(self, first_output: str) -> str:
        for k in self.keys:
            if k.lstrip(".").startswith(first_output):
                return k
        raise KeyError(first_output)

    def call(self, first_output: str, inputs: dict, state: dict | None = None, changed=None):
        key = self.key(first_output)
        spec = self.app.callback_map[key]
        outs = []
        for part in key.strip(".").split("..."):
            cid, prop = part.rsplit(".", 1)
            outs.append({"id": cid, "property": prop})
        ins = [
            {"id": i["id"], "property": i["property"], "value": inputs.get(f"{i['id']}.{i['property']}")}
            for i in spec["inputs"]
        ]
        sts = [
            {"id": s["id"], "property": s["property"], "value": (state or {}).get(f"{s['id']}.{s['property']}")}
            for s in spec["state"]
        ]
        body = {
            "output": key,
            "outputs": outs if len(outs) > 1 else outs[0],
            "inputs": ins,
            "state": sts,
            "changedPropIds": changed or [next(iter(inputs))],
        }
        t0 = time.perf_counter()
        r = self.http.post("/_dash-update-component", json=body)
        dt = time.perf_counter() - t0
        if r.status_code == 204:
            return {}, dt
        if r.status_code != 200:
            raise RuntimeError(f"{first_output}: HTTP {r.status_code}: {r.get_data(as_text=True)[:300]}")
        answer = r.get_json()
        # props a callback sets with dash.set_props come back beside its outputs
        return {**answer.get("response", {}), **answer.get("sideUpdate", {})}, dt


def _value(resp: dict, cid: str, prop: str):
    return resp.get(cid, {}).get(prop)


def first_render(app, root, method: str = "pca") -> tuple[float, dict]:
    """Server time of everything the page asks for on load: index, layout, dependencies and the
    initial callback chain (with the projection already cached on disk)."""
    c = _Client(app)
    t_total = 0.0
    for url in ("/", "/_dash-layout", "/_dash-dependencies"):
        t0 = time.perf_counter()
        r = c.http.get(url)
        t_total += time.perf_counter() - t0
        assert r.status_code == 200, url
    resp, dt = c.call("rec-list.children", {"poll-ask.data": 0}, {"selected.data": [], "listing-sig.data": None})
    t_total += dt
    sel, sig = _value(resp, "selected", "data"), _value(resp, "listing-sig", "data")
    resp, dt = c.call("version.data", {"selected.data": sel, "listing-sig.data": sig})
    t_total += dt
    version = _value(resp, "version", "data")
    resp, dt = c.call("focus.options", {"version.data": version}, {"focus.value": None})
    t_total += dt
    focus = _value(resp, "focus", "value")
    resp, dt = c.call(
        "progress.children",
        {"version.data": version, "method.value": method, "progress-tick-ask.data": None},
        {"proj.data": None},
    )
    t_total += dt
    proj = _value(resp, "proj", "data")
    _, dt = c.call(
        "step.max",
        {"focus.value": focus, "version.data": version},
        {"step.value": 0, "follow.value": ["follow"], "agent.value": 0, "head.value": "mean"},
    )
    t_total += dt
    common = {
        "step.value": 0,
        "proj.data": proj,
        "focus.value": focus,
        "colour.value": "cluster",
        "trail.value": 8,
        "agent.value": 0,
        "head.value": "mean",
        "map-opts.value": ["attention"],
        "version.data": version,
    }
    for first, inputs, state in (
        ("episode-data.data", common, None),
        ("agent-data.data", common, None),
        (
            "timeline-graph.figure",
            {"focus.value": focus, "agent.value": 0, "head.value": "mean", "version.data": version},
            None,
        ),
        ("fig3-graph.figure", {"proj.data": proj, "focus.value": focus, "colour.value": "cluster"}, None),
        ("compare-graph.figure", {"proj.data": proj, "compare-colour.value": "task", "compare-alive.value": []}, None),
        ("paused.data", {"play.n_clicks": 0}, {"paused.data": True}),
    ):
        _, dt = c.call(first, inputs, state)
        t_total += dt
    return t_total, {"focus": focus, "proj": proj, "version": version}


def step_tables(app, ctx, repeats: int, T: int) -> list[float]:
    """Server time of the episode's and the inspected agent's per-step tables, built afresh each
    time (what a change of recording, projection, colouring or agent costs)."""
    from viz_app.dashboard import app as dashboard_app

    c = _Client(app)
    base = {
        "step.value": 0,
        "proj.data": ctx["proj"],
        "focus.value": ctx["focus"],
        "colour.value": "cluster",
        "trail.value": 8,
        "agent.value": 0,
        "head.value": "mean",
        "map-opts.value": ["attention"],
    }
    times = []
    for k in range(repeats):
        dashboard_app._STEP_TABLES.clear()
        resp, dt = c.call("episode-data.data", base, changed=["focus.value"])
        _, dt_agent = c.call("agent-data.data", base, changed=["agent.value"])
        if k == 0:  # the answer is the real thing: the role plot's coordinates of every step
            tables = _value(resp, "episode-data", "data")
            assert tables and len(tables["role"]["xy"]) == T and len(tables["info"]) == T, tables
        times.append(dt + dt_agent)
    return times


def fit_time(method: str, n_points: int, dim: int = 16) -> float:
    import numpy as np

    from viz_app.dashboard.projections import fit_2d

    rng = np.random.default_rng(0)
    centres = rng.normal(0, 3, (4, dim))
    x = centres[rng.integers(0, 4, n_points)] + rng.normal(0, 0.8, (n_points, dim))
    t0 = time.perf_counter()
    fit_2d(x.astype(np.float32), method)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="mcrr bench dashboard", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=150, help="steps of the synthetic recording (default 150)")
    ap.add_argument("--repeats", type=int, default=60, help="per-step table builds to time (default 60)")
    ap.add_argument(
        "--points",
        type=int,
        default=1500,
        help="points for the UMAP timings (default 1500; t-SNE is timed on the recording's steps x 10 agents)",
    )
    ap.add_argument("--no-tsne", action="store_true", help="skip the t-SNE timing")
    ap.add_argument("--no-umap", action="store_true", help="skip the UMAP timings")
    ap.add_argument(
        "--browser",
        action="store_true",
        help="measure in headless Chromium instead (what the user sees; viz_app/dashboard_browser_bench.py)",
    )
    ap.add_argument("--json", action="store_true", help="with --browser: one JSON line per measurement")
    ap.add_argument("--quick", action="store_true", help="with --browser: the short CI mode")
    ap.add_argument("--plotly-js", help="with --browser: serve this plotly.js bundle (MCRR_PLOTLY_JS)")
    args = ap.parse_args(argv)
    if args.browser:
        from viz_app import dashboard_browser_bench

        return dashboard_browser_bench.main(
            (["--json"] if args.json else [])
            + (["--quick"] if args.quick else [])
            + (["--plotly-js", args.plotly_js] if args.plotly_js else [])
        )
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from viz_app.dashboard.app import create_app
    from viz_app.dashboard.data import clear_cache
    from viz_app.dashboard.projections import ProjectionService

    fx = _fixtures()
    rows = []
    with tempfile.TemporaryDirectory(prefix="mcrr-dash-bench-") as tmp:
        root = Path(tmp)
        path = fx.write_recording(root, n_steps=args.steps, seed=0)
        rid = path.relative_to(root).as_posix()
        methods = ["pca"] + ([] if args.no_tsne else ["tsne"])
        warm = ProjectionService()  # fit once and write the cache files, as an earlier process would
        for method in methods:
            st = warm.wait(root, [rid], method, timeout=900)
            assert st.state == "ready", st.error
            if method == "tsne":
                n = st.projection.n_points
                rows.append(
                    (
                        "tsne_s",
                        st.projection.seconds,
                        f"{n} points ({args.steps} steps x 10 agents), 16-d role, sklearn, 1 thread",
                    )
                )
        for method in methods:
            clear_cache()  # a fresh server: trace not yet loaded, projection on disk only
            app = create_app(root)
            t_first, ctx = first_render(app, root, method)
            assert ctx["proj"]["state"] == "ready", ctx["proj"]
            rows.append(
                (
                    f"first_render_{method}_ms",
                    1000 * t_first,
                    f"{method}: index + layout + 10 initial callbacks; projection from its cache file",
                )
            )
        times = step_tables(app, ctx, args.repeats, args.steps)
        ms = sorted(1000 * t for t in times)
        rows.append(
            (
                "step_tables_ms",
                statistics.median(ms),
                f"{methods[-1]}: median of {len(ms)} (p95 {ms[int(0.95 * (len(ms) - 1))]:.1f}, max {ms[-1]:.1f})",
            )
        )
    if not args.no_umap:
        first = fit_time("umap", args.points)
        rows.append(("umap_first_s", first, f"{args.points} points, n_neighbors 15, includes numba compilation"))
        rows.append(("umap_s", fit_time("umap", args.points), f"{args.points} points, second call (compiled)"))
    if args.points != args.steps * 10 and not args.no_tsne:
        rows.append(("tsne_points_s", fit_time("tsne", args.points), f"{args.points} synthetic points"))

    print(f"mcrr bench dashboard · {args.steps}-step, 10-agent recording · python {sys.version.split()[0]}")
    print(f"{'measurement':<22}{'value':>12}  {'target':>10}  note")
    for name, value, note in rows:
        unit = "ms" if name.endswith("_ms") else "s"
        target = TARGETS.get(name)
        tgt = f"< {target:.0f} {unit}" if target else ""
        print(f"{name:<22}{value:>10.2f} {unit:<2} {tgt:>10}  {note}")
    for name, value, note in rows:
        rec = {"bench": "dashboard", "metric": name, "value": round(value, 4), "steps": args.steps, "note": note}
        if name in TARGETS:
            rec["target"] = TARGETS[name]
            rec["ok"] = value < TARGETS[name]
        print(json.dumps(rec))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
