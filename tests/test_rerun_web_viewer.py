"""A recording opened in Rerun's web viewer, as a reader without a GPU would: `rerun --web-viewer`
on 127.0.0.1 serves the .rrd, headless Chromium opens it with the WebGL renderer (WebGPU on a
software rasterizer fails with "createBuffer failed, size (33554432) is too large"), and the test
waits until the viewer holds the recording and its layout, checks it did not crash, and saves a
screenshot to test-artifacts/rerun/. Skipped without Chromium, Playwright or the rerun binary.
"""

from __future__ import annotations

import base64
import shutil
import socket
import subprocess
import time
from pathlib import Path
from urllib.parse import quote

import pytest

rr = pytest.importorskip("rerun")
sync_api = pytest.importorskip("playwright.sync_api")

from viz_app import rerun_stream as rs  # noqa: E402
from viz_app.browser_harness import CHROMIUM as HARNESS_CHROMIUM  # noqa: E402
from viz_app.browser_harness import CHROMIUM_ARGS  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts" / "rerun"
CHROMIUM = next(
    (
        p
        for p in (HARNESS_CHROMIUM, shutil.which("chromium") or "", shutil.which("chromium-browser") or "")
        if p and Path(p).exists()
    ),
    None,
)
LOAD_TIMEOUT_S = 420  # the wasm viewer on a software rasterizer; minutes on a busy 2-core machine
CRASH_TEXTS = ("Rerun has crashed", "An error occurred during loading")

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, proc: subprocess.Popen, deadline: float) -> None:
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.time() > deadline or proc.poll() is not None:
                pytest.fail(f"rerun --web-viewer did not listen on {port}")
            time.sleep(0.1)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A synthetic MMM battle (10 v 10, 40 steps) logged by the Rerun stream into an .rrd."""
    from viz_app.synthetic_traces import make_trace

    trace = make_trace(n_steps=40, seed=3)
    path = tmp_path_factory.mktemp("web") / "episode.rrd"
    rec = rr.RecordingStream(rs.APPLICATION_ID, recording_id=rs.recording_id(trace))
    rec.save(str(path))
    rs.log_trace(trace, rec)
    rec.flush()
    rec.disconnect()
    return trace, path


def _viewer_state(page) -> bytes:
    """The viewer's state (a protobuf message) as bytes; b"" before the viewer has started."""
    got = page.evaluate("""async () => {
        if (window._handle === undefined) return null;
        const s = await window._handle.viewer_state();
        return Array.from(s);
    }""")
    return bytes(got or [])


def _crash_text(page) -> str:
    text = page.evaluate("(() => { const e = document.getElementById('center_text'); return e ? e.innerText : ''; })()")
    panicked = page.evaluate("window._handle !== undefined && window._handle.has_panicked()")
    return "Rerun has crashed" if panicked else next((t for t in CRASH_TEXTS if t in (text or "")), "")


def test_web_viewer_opens_the_recording_without_crashing(recording):
    trace, rrd = recording
    exe = rs.find_rerun_binary()
    if exe is None:
        pytest.skip("no rerun binary")
    web_port, grpc_port = _free_port(), _free_port()
    server = subprocess.Popen(
        [
            exe,
            "--web-viewer",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(web_port),
            "--port",
            str(grpc_port),
            str(rrd),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    console: list[str] = []
    try:
        deadline = time.time() + LOAD_TIMEOUT_S
        _wait_for_port(web_port, server, deadline)
        _wait_for_port(grpc_port, server, deadline)
        source = quote(f"rerun+http://127.0.0.1:{grpc_port}/relay", safe="")
        url = f"http://127.0.0.1:{web_port}/?url={source}&renderer=webgl"
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.on("console", lambda m: console.append(m.text) if m.type == "error" else None)
            page.goto(url)
            rec_id = rs.recording_id(trace).encode()
            state = b""
            while time.time() < deadline:
                assert not _crash_text(page), f"the web viewer crashed: {_crash_text(page)}; console: {console[-3:]}"
                state = _viewer_state(page)
                if rec_id in state and b"a0 attention" in state:  # the recording and its blueprint
                    break
                time.sleep(2)
            assert rec_id in state, f"the viewer did not load {rrd.name} in {LOAD_TIMEOUT_S} s"
            assert b"a0 attention" in state, "the recording's blueprint did not reach the viewer"
            time.sleep(20)  # let the views draw the data
            assert not _crash_text(page), f"the web viewer crashed: {_crash_text(page)}"
            assert not any("Rerun has crashed" in m for m in console), console[-3:]
            # through CDP: page.screenshot() waits for web fonts, which the canvas app never settles
            shot = page.context.new_cdp_session(page).send("Page.captureScreenshot", {"format": "png"})["data"]
            (ARTIFACTS / "web_viewer.png").write_bytes(base64.b64decode(shot))
            browser.close()
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
