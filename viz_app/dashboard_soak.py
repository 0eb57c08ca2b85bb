"""Soak test of the dashboard: several Chromium tabs against one server while a replay grows a trace.

    mcrr bench dashboard --soak [--minutes 10] [--tabs 4] [--seed 0]

Setup, in a temporary folder: an untrained checkpoint (random weights, source tasks 2s3z and
3s5z), four recordings replayed from it, and a live replay (a subprocess) that keeps
re-recording one episode with a trace rewrite every 5 steps, so one listed trace is always
growing. The server is `mcrr dashboard` in its own process; Chromium (Debian's, through
Playwright) opens `--tabs` tabs that, in turn, step (typed step, arrow keys, play / pause),
switch recordings, switch projections (PCA, t-SNE, UMAP) and switch tabs (episode, Figure 3,
comparison).

The first two actions switch two tabs to t-SNE and UMAP, so what a method costs the server the
first time (imports, UMAP's numba compilation: some 100 MB) falls in the warm-up (the first
quarter). The server's stderr (its access log, a line per request) is read as it comes
(`_ServerLog`): a pipe nobody reads fills and blocks the server.

Reported: callback requests (count, p50 / p95 / max time from request to last byte, as Chromium
measured it), errors (HTTP >= 400, failed requests, JavaScript errors, error lines in the page,
a tab that stopped answering a step change at the end), 5xx answers and tracebacks in the
server's log, the server's resident memory (peak, median around the end of the warm-up and
over the last 20 s), and per tab: callbacks answered, callback requests still in flight at the
end, JS heap and event listeners (after a forced garbage collection) at the first and the last
sample. `--trace FILE` writes every sample (each tab every 15 s, the server's memory every 5 s,
the projection clicks) as JSON lines.
"""

from __future__ import annotations

import json
import os
import random
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from .browser_harness import CHROMIUM
from .browser_harness import CHROMIUM_ARGS as _BASE_ARGS

CHROMIUM_ARGS = [
    *_BASE_ARGS,
    # every tab keeps polling and drawing as if it were in front (4 windows side by side)
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
    "--disable-renderer-backgrounding",
]
TASKS = ("2s3z", "3s5z")
METHOD_WEIGHTS = {"PCA": 0.5, "t-SNE": 0.35, "UMAP": 0.15}
WARMUP_METHODS = ("t-SNE", "UMAP")
ACTIONS = {"step": 0.4, "arrows": 0.15, "recording": 0.2, "projection": 0.1, "play": 0.08, "tab": 0.07}
LIVE_DIR = "soak-live"  # under the recordings folder: the live replay's trace
LIVE_REPLAY = r"""
import sys, itertools
from mcrr_core.learn.loading import load_trained
from mcrr_core.replay.runner import replay_checkpoint
import torch
torch.set_num_threads(1)
loaded = load_trained(sys.argv[1])
for k in itertools.count():
    replay_checkpoint(loaded, sys.argv[2], episodes=1, seed=k % 3, epsilon=0.3, out_dir=sys.argv[3],
                      live_every=5, log=lambda *_: None)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class _MemoryProbe(threading.Thread):
    def __init__(self, pid: int, every_s: float = 1.0):
        super().__init__(daemon=True, name="mcrr-soak-memory")
        self.pid, self.every = pid, every_s
        self.samples: list[tuple[float, int]] = []  # (seconds since start, RSS kB)
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def run(self):
        while not self.stop.is_set():
            kb = _rss_kb(self.pid)
            if kb is not None:
                self.samples.append((time.monotonic() - self.t0, kb))
            self.stop.wait(self.every)

    def median_mb(self, lo_s: float, hi_s: float) -> float | None:
        got = [kb for t, kb in self.samples if lo_s <= t <= hi_s]
        return statistics.median(got) / 1024 if got else None


ACCESS_LINE = re.compile(r'"[A-Z]+ \S+ HTTP/[\d.]+" (\d{3}) ')


class _ServerLog(threading.Thread):
    """Reads the server's stderr as it comes: its access log (one line per request) and errors.

    The server writes every request's log line to stderr and blocks in that write while the pipe
    is full (64 KiB on Linux); the request threads queue behind the logging handler's lock, so a
    server whose stderr nobody reads stops answering after some 900 requests. Counted: requests
    and 5xx answers by the access log, tracebacks; kept: the last lines that are not access lines."""

    def __init__(self, stream, keep: int = 40):
        super().__init__(daemon=True, name="mcrr-soak-server-log")
        self.stream = stream
        self.requests = self.http_5xx = self.tracebacks = 0
        self.tail: list[str] = []
        self.keep = keep

    def run(self):
        for line in self.stream:
            m = ACCESS_LINE.search(line)
            if m:
                self.requests += 1
                self.http_5xx += m.group(1).startswith("5")
                continue
            self.tracebacks += line.startswith("Traceback")
            self.tail = [*self.tail[-(self.keep - 1) :], line.rstrip()]


def _prepare(root: Path, log) -> Path:
    """An untrained checkpoint and four replayed recordings under root; returns the checkpoint."""
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.replay.runner import replay_checkpoint

    torch.set_num_threads(1)
    ckpt = save_untrained_checkpoint(root.parent / "soak-checkpoint", source_tasks=TASKS)
    for task in TASKS:
        replay_checkpoint(
            ckpt, task, episodes=2, seed=0, epsilon=0.2, out_dir=root / f"soak-{task}-s0", log=lambda *_: None
        )
    log(f"soak: checkpoint and {2 * len(TASKS)} recordings written under {root}")
    return ckpt


def _wait_http(url: str, proc, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            urllib.request.urlopen(url, timeout=2).read()
            return
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("soak: the dashboard did not start") from None
            time.sleep(0.3)


class _Tab:
    """One Chromium tab and what it saw."""

    def __init__(self, page, k: int):
        self.page, self.k = page, k
        self.times_ms: list[float] = []
        self.errors: list[str] = []
        self.open: dict = {}  # callback request -> (monotonic time sent, its output)
        self.sent = 0
        self.method = None  # the projection it clicked last
        self.cdp = page.context.new_cdp_session(page)
        self.cdp.send("Performance.enable")
        page.on("request", self._sent)
        page.on("requestfinished", self._finished)
        page.on("requestfailed", self._failed)
        page.on(
            "response", lambda r: self.errors.append(f"tab {k}: HTTP {r.status} {r.url}") if r.status >= 400 else None
        )
        page.on("pageerror", lambda e: self.errors.append(f"tab {k}: page error {e}"))
        page.on(
            "console", lambda m: self.errors.append(f"tab {k}: console {m.text[:200]}") if m.type == "error" else None
        )

    def _sent(self, req):
        if "_dash-update-component" in req.url:
            self.sent += 1
            try:
                output = json.loads(req.post_data or "{}").get("output", "?")
            except ValueError:
                output = "?"
            self.open[req] = (time.monotonic(), str(output)[:80])

    def _failed(self, req):
        if "_dash-update-component" in req.url:
            self.open.pop(req, None)
            self.errors.append(f"tab {self.k}: request failed {req.url} {req.failure}")

    def sample(self, t0: float) -> dict:
        """In-flight callback requests and the page's counters (CDP Performance.getMetrics, after a
        full garbage collection, so the heap and listener counts are what the page still holds)."""
        now = time.monotonic()
        try:
            self.cdp.send("HeapProfiler.collectGarbage")
            m = {x["name"]: x["value"] for x in self.cdp.send("Performance.getMetrics")["metrics"]}
        except Exception as e:  # a crashed page
            return {"t": round(now - t0, 1), "tab": self.k, "error": f"{type(e).__name__}: {e}"[:200]}
        oldest = min(self.open.values(), default=None)
        return {
            "t": round(now - t0, 1),
            "tab": self.k,
            "sent": self.sent,
            "answered": len(self.times_ms),
            "in_flight": len(self.open),
            "oldest_s": round(now - oldest[0], 1) if oldest else 0,
            "oldest_output": oldest[1] if oldest else None,
            **{k: m.get(k) for k in ("JSHeapUsedSize", "Nodes", "JSEventListeners", "Documents", "LayoutObjects")},
        }

    def _finished(self, req):
        if "_dash-update-component" in req.url:
            self.open.pop(req, None)
            t = req.timing
            if t and t.get("responseEnd", -1) >= 0:
                self.times_ms.append(float(t["responseEnd"]))


def _act(tab: _Tab, rng: random.Random, method: str | None = None) -> str:
    """One random action in the tab (or, given a method, a click on that projection)."""
    page = tab.page
    action = "projection" if method else rng.choices(list(ACTIONS), weights=list(ACTIONS.values()))[0]
    short = 5000
    if action == "step":
        box = page.locator("#step input[type=number]")
        top = int(page.locator("#step [role=slider]").get_attribute("aria-valuemax", timeout=short) or 0)
        box.fill(str(rng.randint(0, max(top, 0))), timeout=short)
        box.press("Enter", timeout=short)
    elif action == "arrows":
        thumb = page.locator("#step [role=slider]")
        for _ in range(rng.randint(1, 5)):
            thumb.press(rng.choice(["ArrowRight", "ArrowLeft"]), timeout=short)
    elif action == "recording":
        rows = page.locator("#rec-list .rec-btn:not([disabled])")
        n = rows.count()
        if n:
            rows.nth(rng.randrange(n)).click(timeout=short)
            selected = page.locator("#rec-list .rec-btn.selected")
            if selected.count() > 2:
                selected.first.click(timeout=short)
            elif selected.count() == 0:
                rows.nth(rng.randrange(n)).click(timeout=short)
    elif action == "projection":
        name = method or rng.choices(list(METHOD_WEIGHTS), weights=list(METHOD_WEIGHTS.values()))[0]
        tab.method = name
        page.locator("#method label", has_text=name).click(timeout=short)
    elif action == "play":
        page.locator("#play").click(timeout=short)
        try:
            page.wait_for_timeout(rng.randint(500, 1500))
            page.locator("#play").click(timeout=short)
        finally:
            _pause(page)
    else:
        name = rng.choice(["Episode", "Figure 3", "Cross-task", "Episode"])
        page.locator("#tabs .tab", has_text=name).click(timeout=short)
    return action


def _pause(page, timeout_ms: int = 30_000) -> None:
    """Play ends paused: a click that timed out under load (or one that is still on its way)
    must not leave the tab playing, which would step on from any step typed later."""
    from playwright.sync_api import expect

    play = page.locator("#play")
    deadline = time.monotonic() + timeout_ms / 1000
    while "playing" in (play.get_attribute("class", timeout=5000) or "") and time.monotonic() < deadline:
        play.click(timeout=5000)
        try:
            expect(play).not_to_have_class("play-btn playing", timeout=5000)
        except AssertionError:
            pass


def _still_answers(tab: _Tab, timeout_ms: int = 60_000) -> bool:
    """At the end: the tab shows the episode, paused, and a typed step is drawn."""
    from playwright.sync_api import expect

    page = tab.page
    try:
        page.locator("#tabs .tab", has_text="Episode").click(timeout=10_000)
        _pause(page)
        follow = page.locator("#follow input")
        if follow.is_checked(timeout=10_000):
            follow.click(timeout=10_000)  # a live focus recording would pull the step to its end
        rows = page.locator("#rec-list .rec-btn:not([disabled])")
        page.wait_for_timeout(2500)  # the selection of the last clicks has come back
        if page.locator("#rec-list .rec-btn.selected").count() == 0:
            rows.first.click(timeout=10_000)
        box = page.locator("#step input[type=number]")
        box.fill("1", timeout=10_000)
        box.press("Enter", timeout=10_000)
        expect(page.locator("#step-label")).to_contain_text("step 1 /", timeout=timeout_ms)
        return True
    except Exception as e:  # a Playwright timeout: the tab no longer answers
        try:
            shown = page.locator("#step-label").inner_text(timeout=5000)
            play = page.locator("#play").get_attribute("class", timeout=5000)
            state = page.evaluate(
                """() => ({ view: window.mcrrStepView || null,
                    box: (document.querySelector('#step input[type=number]') || {}).value,
                    slider: (document.querySelector('#step [role=slider]') || {getAttribute: () => null})
                        .getAttribute('aria-valuenow') })"""
            )
        except Exception:
            shown = play = state = "?"
        tab.errors.append(
            f"tab {tab.k}: did not answer a step change at the end ({type(e).__name__}; it shows {shown!r}, "
            f"play button {play!r}, {len(tab.open)} callbacks in flight; page state {state})"
        )
        return False


def _page_alerts(tab: _Tab) -> list[str]:
    """Error lines the page shows: projection failures and alerts about the selection."""
    texts = []
    for sel in (".progress-error", "#focus-alerts .alert"):
        loc = tab.page.locator(sel)
        for i in range(loc.count()):
            texts.append(f"tab {tab.k}: page shows {loc.nth(i).inner_text()[:200]!r}")
    return texts


def _mb(sample) -> float | None:
    v = (sample or {}).get("JSHeapUsedSize")
    return None if v is None else round(v / 2**20, 1)


def run_soak(
    minutes: float = 10.0, tabs: int = 4, seed: int = 0, log=print, trace_path=None, sample_every_s: float = 15.0
) -> list[dict]:
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise SystemExit(f"mcrr bench dashboard --soak: needs Chromium at {CHROMIUM} (apt-get install chromium)")
    duration = 60.0 * float(minutes)
    warmup = duration / 4
    rng = random.Random(seed)
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    repo = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(repo)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    procs = []
    with tempfile.TemporaryDirectory(prefix="mcrr-soak-") as tmp:
        root = Path(tmp) / "recordings"
        root.mkdir()
        ckpt = _prepare(root, log)
        port = _free_port()
        url = f"http://127.0.0.1:{port}/"
        server = subprocess.Popen(
            [sys.executable, "-m", "mcrr_core.cli", "dashboard", "--recordings", str(root), "--port", str(port)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        server_log = _ServerLog(server.stderr)
        server_log.start()
        procs.append(server)
        live = subprocess.Popen(
            [sys.executable, "-c", LIVE_REPLAY, str(ckpt), TASKS[1], str(root / LIVE_DIR)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        procs.append(live)
        try:
            _wait_http(url, server)
            probe = _MemoryProbe(server.pid)
            probe.start()
            counts = {a: 0 for a in ACTIONS}
            action_errors = []
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                context = browser.new_context(viewport={"width": 1400, "height": 950})
                open_tabs = []
                for k in range(tabs):
                    page = context.new_page()
                    tab = _Tab(page, k)
                    page.goto(url, timeout=60_000)
                    page.locator("#rec-list .rec-btn").first.wait_for(timeout=60_000)
                    page.locator("#step [role=slider]").wait_for(timeout=60_000)
                    open_tabs.append(tab)
                log(
                    f"soak: {tabs} tabs open on {url} after {time.monotonic() - probe.t0:.1f} s; "
                    f"running {minutes:g} min"
                )
                t_start = time.monotonic()
                t_end = t_start + duration
                k = 0
                samples, next_sample = [], 0.0
                while time.monotonic() < t_end:
                    if time.monotonic() >= next_sample:
                        next_sample = time.monotonic() + sample_every_s
                        samples += [t.sample(probe.t0) for t in open_tabs]
                    tab = open_tabs[k % tabs]
                    k += 1
                    try:
                        # the first actions fit each non-default projection once: what a method costs
                        # the first time (imports, UMAP's numba compilation) lands in the warm-up
                        action = _act(tab, rng, WARMUP_METHODS[k - 1] if k <= len(WARMUP_METHODS) else None)
                        counts[action] += 1
                        if action == "projection":  # which method, when: a first fit's memory is warm-up
                            samples.append(
                                {"t": round(time.monotonic() - probe.t0, 1), "tab": tab.k, "projection": tab.method}
                            )
                    except Exception as e:  # a control that did not respond within 5 s
                        action_errors.append(f"tab {tab.k}: {type(e).__name__}: {str(e).splitlines()[0][:160]}")
                    tab.page.wait_for_timeout(rng.randint(100, 400))  # (Playwright delivers events meanwhile)
                samples += [t.sample(probe.t0) for t in open_tabs]
                alive = [_still_answers(t) for t in open_tabs]
                samples += [t.sample(probe.t0) for t in open_tabs]
                if trace_path:
                    rss = [{"t": round(t, 1), "server_rss_mb": round(kb / 1024, 1)} for t, kb in probe.samples[::5]]
                    lines = sorted(samples + rss, key=lambda x: x.get("t", 0))
                    Path(trace_path).write_text("\n".join(json.dumps(x) for x in lines) + "\n")
                alerts = [a for t in open_tabs for a in _page_alerts(t)]
                times = sorted(ms for t in open_tabs for ms in t.times_ms)
                errors = [e for t in open_tabs for e in t.errors]
                browser.close()
            probe.stop.set()
            probe.join()
            server_alive = server.poll() is None
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.terminate()
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
        server_log.join(timeout=10)
    tracebacks = server_log.tracebacks
    n = len(times)

    def pct(q):
        return times[min(n - 1, int(q * (n - 1)))] if n else float("nan")

    peak = max((kb for _, kb in probe.samples), default=0) / 1024
    run0 = t_start - probe.t0  # the memory probe started before the tabs were opened
    at_warmup = probe.median_mb(run0 + warmup - 10, run0 + warmup + 10)
    at_end = probe.median_mb(run0 + duration - 20, run0 + duration)
    first = {x["tab"]: x for x in samples[::-1] if "error" not in x}
    last = {x["tab"]: x for x in samples if "error" not in x}
    n_errors = len(errors) + tracebacks + (0 if server_alive else 1)  # a silent tab is in errors
    row = {
        "bench": "dashboard-soak",
        "minutes": minutes,
        "tabs": tabs,
        "actions": sum(counts.values()),
        "callbacks": n,
        "p50_ms": round(pct(0.5), 1),
        "p95_ms": round(pct(0.95), 1),
        "max_ms": round(pct(1.0), 1),
        "errors": n_errors,
        "tabs_answering": sum(alive),
        "http_5xx": max(server_log.http_5xx, sum("HTTP 5" in e for e in errors)),
        "server_requests": server_log.requests,
        "slow_controls": len(action_errors),
        "page_alerts": len(alerts),
        "server_tracebacks": tracebacks,
        "peak_rss_mb": round(peak, 1),
        "rss_after_warmup_mb": None if at_warmup is None else round(at_warmup, 1),
        "rss_end_mb": None if at_end is None else round(at_end, 1),
        # per tab: callbacks answered, requests still in flight at the end, JS heap (MB) and
        # event listeners at the first and the last sample
        "tab_callbacks": [len(t.times_ms) for t in open_tabs],
        "tab_in_flight_end": [last.get(t.k, {}).get("in_flight") for t in open_tabs],
        "tab_heap_mb": [[_mb(first.get(t.k)), _mb(last.get(t.k))] for t in open_tabs],
        "tab_listeners": [
            [first.get(t.k, {}).get("JSEventListeners"), last.get(t.k, {}).get("JSEventListeners")] for t in open_tabs
        ],
    }
    log(f"soak: actions {json.dumps(counts)}")
    for line in server_log.tail[-10:] if n_errors else []:
        log(f"soak: server: {line}")
    for line in (errors + alerts + action_errors)[:40]:
        log(f"soak: {line}")
    return [row]


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m viz_app.dashboard_soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--tabs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trace", help="write per-tab samples (in-flight requests, page counters) as JSON lines")
    args = ap.parse_args(argv)
    for row in run_soak(args.minutes, args.tabs, args.seed, trace_path=args.trace):
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
