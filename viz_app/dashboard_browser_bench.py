"""Benchmark the dashboard where the user is: in Debian's headless Chromium, driven by Playwright.

    mcrr bench dashboard --browser [--json] [--quick]
    python -m viz_app.dashboard_browser_bench [--json] [--quick] [--plotly-js PATH]

The app runs in a subprocess on a free 127.0.0.1 port over a temporary folder holding the
synthetic 10-agent, 150-step recording of viz_app/synthetic_traces.py (its PCA projection
fitted once beforehand, as `mcrr replay --projections pca` leaves it). Each figure is a wall
time in the browser, from the user's action to the page showing its answer; for a key or a
click, from the input event's timestamp to the animation frame that shows the answer (the
browser's Event Timing definition; Playwright's own checks before it dispatches the input are
not the user's wait):

    first_plot_ms        navigation -> the role plot drawn (its title names the step)
    step_change_p50_ms   right arrow (the slider's thumb focused) -> the role plot's and the map's titles
                         show the new step
    step_change_p95_ms
    agent_change_ms      the next agent picked in the inspector's dropdown -> the entity attention heatmap
                         retitled
    tsne_1500_s          t-SNE picked -> "t-SNE ready" (1,500 points: fitted in the server's background)
    held_key_lag_steps   steps between the target and the drawn step right after 20 arrow presses
                         30 ms apart (a held key's auto-repeat), i.e. how far the view is behind
    play_steps_per_s     steps drawn per second while playing, over 3 s

--quick: a 40-step recording, 5 step changes, no t-SNE, 1.5 s of play (the CI test's mode; it
prints the figures without judging them). --repo PATH serves the dashboard of another checkout
(an A/B against another version; the measurements use only what both versions have).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from .browser_harness import CHROMIUM, CHROMIUM_ARGS

TARGETS = {
    "first_plot_ms": ("<=", 2000.0),
    "step_change_p50_ms": ("<=", 120.0),
    "step_change_p95_ms": ("<=", 250.0),
    "agent_change_ms": ("<=", 300.0),
    "tsne_1500_s": ("<=", 10.0),
    "held_key_lag_steps": ("<=", 2.0),
    "play_steps_per_s": (">=", 8.0),
}
VIEWPORT = {"width": 1500, "height": 1000}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(
    root: Path, port: int, plotly_js: str | None = None, timeout: float = 60.0, repo: Path | None = None
) -> subprocess.Popen:
    """The dashboard over `root` in a subprocess, once it answers on 127.0.0.1:port."""
    repo = Path(repo) if repo else Path(__file__).resolve().parents[1]
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        NUMBA_NUM_THREADS="1",
        PYTHONPATH=os.pathsep.join([str(repo)] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
    )
    if plotly_js:
        env["MCRR_PLOTLY_JS"] = plotly_js
    else:
        env.pop("MCRR_PLOTLY_JS", None)
    # the server's log goes to a file: a pipe nobody reads fills up and blocks the server
    log = tempfile.NamedTemporaryFile(prefix="mcrr-dashboard-", suffix=".log", delete=False)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from viz_app.dashboard.app import run_dashboard; "
            "run_dashboard(sys.argv[1], port=int(sys.argv[2]))",
            str(root),
            str(port),
        ],
        cwd=repo,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    proc.log_path = Path(log.name)
    log.close()
    deadline = time.monotonic() + timeout
    while True:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1).read()
            return proc
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                out = proc.log_path.read_text(errors="replace")[-2000:]
                raise RuntimeError(f"dashboard did not start on port {port}: {out}") from None
            time.sleep(0.2)


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
    getattr(proc, "log_path", Path("/nonexistent")).unlink(missing_ok=True)


def _role_step(page) -> int | None:
    return page.evaluate("""() => { const t = document.querySelector('#role-graph .gtitle');
        const m = t && /step (\\d+)/.exec(t.textContent); return m ? Number(m[1]) : null; }""")


def _wait_role_step(page, step: int, timeout_ms: float = 30000, map_too: bool = True) -> float | None:
    """Until the role plot's title names `step` (and, with map_too, the map's: both redrawn).
    Returns the ms from the input event armed by _arm_input (None if none was) to that frame."""
    return page.wait_for_function(
        """([s, mapToo]) => { const t = document.querySelector('#role-graph .gtitle');
        const m = document.querySelector('#map-graph .gtitle');
        const ok = t && new RegExp('step ' + s + '$').test(t.textContent)
            && (!mapToo || (m && new RegExp('step ' + s + ' ').test(m.textContent)));
        return ok && { ms: window.__mcrrInputAt == null ? null : performance.now() - window.__mcrrInputAt }; }""",
        arg=[step, map_too],
        polling="raf",
        timeout=timeout_ms,
    ).json_value()["ms"]


def _arm_input(page, event: str) -> None:
    """Note the timestamp of the next `event` (keydown, pointerdown) the page receives: a figure
    runs from the user's input event to the animation frame that shows the answer (as the
    browser's Event Timing does), so Playwright's own work before it dispatches the input (for a
    click: scrolling, waiting for the element to be stable, 50-80 ms) is not counted."""
    page.evaluate(
        """(ev) => { window.__mcrrInputAt = null;
        document.addEventListener(ev, (e) => { window.__mcrrInputAt = e.timeStamp; }, { capture: true, once: true }); }""",
        event,
    )


def measure(url: str, quick: bool, n_steps: int) -> dict:
    from playwright.sync_api import sync_playwright

    out: dict[str, float] = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        # -- first plot
        t0 = time.perf_counter()
        page.goto(url, wait_until="commit")
        _wait_role_step(page, 0, 60000, map_too=False)
        out["first_plot_ms"] = 1000 * (time.perf_counter() - t0)
        page.wait_for_function("() => /PCA ready/.test(document.querySelector('#progress').textContent)", timeout=60000)
        page.wait_for_timeout(500)  # let the initial callbacks settle
        # -- step changes: the right arrow, one at a time
        times = []
        page.locator("#step [role=slider]").focus()
        for _k in range(5 if quick else 30):
            want = (_role_step(page) or 0) + 1
            _arm_input(page, "keydown")
            page.keyboard.press("ArrowRight")
            times.append(_wait_role_step(page, want))
            page.wait_for_timeout(30)
        times.sort()
        out["step_change_p50_ms"] = statistics.median(times)
        out["step_change_p95_ms"] = times[min(len(times) - 1, int(round(0.95 * (len(times) - 1))))]
        # -- agent change: the next agent in the inspector's dropdown
        page.wait_for_timeout(300)
        head_title = page.locator("#attn-heat .gtitle").first.text_content()
        page.locator("#agent").click()
        options = page.get_by_role("option", name=re.compile(r"\d+ \(\w+\)"))  # the agents, "ally 1 (marine)"
        options.nth(1).wait_for(timeout=30000)
        pick = options.nth(2 if options.nth(1).get_attribute("aria-selected") == "true" else 1)
        _arm_input(page, "pointerdown")
        pick.click()
        out["agent_change_ms"] = page.wait_for_function(
            """(old) => { const t = document.querySelector('#attn-heat .gtitle');
            return t && t.textContent !== old && performance.now() - window.__mcrrInputAt; }""",
            arg=head_title,
            polling="raf",
            timeout=30000,
        ).json_value()
        # -- held key: 20 presses 30 ms apart, then how far behind the drawn step is
        page.wait_for_timeout(500)
        page.locator("#step [role=slider]").focus()
        start = _role_step(page) or 0
        presses = 20 if not quick else 8
        for _ in range(presses):
            page.keyboard.press("ArrowRight")
            page.wait_for_timeout(30)
        target = min(start + presses, n_steps - 1)
        drawn = _role_step(page) or 0
        out["held_key_lag_steps"] = float(max(0, target - drawn))
        t0 = time.perf_counter()
        _wait_role_step(page, target)
        out["held_key_catch_up_ms"] = 1000 * (time.perf_counter() - t0)
        # -- play
        page.locator("#play").click()
        page.wait_for_function("() => document.getElementById('play').classList.contains('playing')", timeout=10000)
        s0, t0 = _role_step(page) or 0, time.perf_counter()
        seen = set()
        dur = 1.5 if quick else 3.0
        while time.perf_counter() - t0 < dur:
            s = _role_step(page)
            if s is not None:
                seen.add(s)
            page.wait_for_timeout(15)
        s1, dt = _role_step(page) or 0, time.perf_counter() - t0
        page.locator("#play").click()
        advanced = (s1 - s0) % n_steps
        out["play_steps_per_s"] = advanced / dt
        # -- t-SNE in the background (the PCA plot stays while it fits)
        if not quick:
            t0 = time.perf_counter()
            page.locator("#method label", has_text="t-SNE").click()
            page.wait_for_function(
                "() => /t-SNE ready/.test(document.querySelector('#progress').textContent)", timeout=600000, polling=100
            )
            out["tsne_1500_s"] = time.perf_counter() - t0
        browser.close()
    return out


def run(quick: bool = False, plotly_js: str | None = None, as_json: bool = False, repo: str | None = None) -> dict:
    from viz_app.dashboard.projections import ProjectionService
    from viz_app.synthetic_traces import write_recording

    n_steps = 40 if quick else 150
    with tempfile.TemporaryDirectory(prefix="mcrr-dash-browser-") as tmp:
        root = Path(tmp)
        path = write_recording(root, n_steps=n_steps, seed=0)
        st = ProjectionService().wait(root, [path.relative_to(root).as_posix()], "pca")
        assert st.state == "ready", st.error
        port = free_port()
        proc = start_server(root, port, plotly_js, repo=repo)
        try:
            res = measure(f"http://127.0.0.1:{port}/", quick, n_steps)
        finally:
            stop_server(proc)
    from viz_app.dashboard.app import plotly_bundle_path

    served = plotly_bundle_path(plotly_js)  # the server's choice: the argument, else the fetched bundle
    bundle = f"partial ({served.name})" if served else "full plotly.js (Dash's)"
    print(
        f"mcrr bench dashboard --browser · headless {CHROMIUM} · {n_steps}-step 10-agent recording · "
        f"plotly: {bundle} · load average {os.getloadavg()[0]:.1f}" + (f" · app from {repo}" if repo else "")
    )
    print(f"{'measurement':<22}{'value':>10}  {'target':>9}")
    for name, value in res.items():
        op, tgt = TARGETS.get(name, ("", None))
        print(f"{name:<22}{value:>10.2f}  {(op + ' ' + format(tgt, 'g')) if tgt is not None else '':>9}")
    if as_json:
        for name, value in res.items():
            rec = {
                "bench": "dashboard-browser",
                "metric": name,
                "value": round(value, 3),
                "steps": n_steps,
                "plotly": bundle,
                "quick": quick,
            }
            if name in TARGETS:
                op, tgt = TARGETS[name]
                rec.update(target=tgt, ok=(value <= tgt) if op == "<=" else (value >= tgt))
            print(json.dumps(rec))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="mcrr bench dashboard --browser", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run: 40 steps, no t-SNE (the CI test's mode)")
    ap.add_argument("--json", action="store_true", help="also print one JSON line per measurement")
    ap.add_argument("--plotly-js", help="serve this plotly.js bundle instead of Dash's (MCRR_PLOTLY_JS)")
    ap.add_argument("--repo", help="serve the dashboard of this checkout instead (A/B against another version)")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"mcrr bench dashboard --browser: {CHROMIUM} not found (apt-get install -y chromium)")
    run(
        quick=args.quick,
        plotly_js=args.plotly_js or os.environ.get("MCRR_PLOTLY_JS"),
        as_json=args.json,
        repo=args.repo,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
