"""The dashboard end to end in a real headless Chromium (Debian's /usr/bin/chromium).

The app runs in a subprocess on a free 127.0.0.1 port over a temporary recordings folder of
synthetic traces (and one damaged file); Playwright drives the page like a researcher: pick a
recording, move the slider, switch projection, play, inspect an agent's attention, open the
Figure 3 and comparison tabs. Screenshots land in test-artifacts/dashboard/.
"""
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from viz_app.synthetic_traces import make_trace, write_recording
from mcrr_core.replay.trace import save_trace

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts" / "dashboard"

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(),
                                reason="Debian's chromium is not installed (apt-get install -y chromium)")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("recordings")
    write_recording(root, task="MMM", task_kind="source", seed=0, n_steps=60)
    write_recording(root, task="MMM1", task_kind="unseen", seed=1, n_steps=60, won=False,
                    allies=("marauder",) + ("marine",) * 7 + ("medivac",))
    bad = root / "broken-run" / "episode_000.trace.safetensors"
    bad.parent.mkdir()
    bad.write_bytes(b"\x20\x00\x00\x00\x00\x00\x00\x00{this is not a trace header")
    port = _free_port()
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1", PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from viz_app.dashboard.app import run_dashboard; "
                             "run_dashboard(sys.argv[1], port=int(sys.argv[2]))", str(root), str(port)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 30
    while True:
        try:
            urllib.request.urlopen(url, timeout=1).read()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"dashboard did not start: {proc.stdout.read().decode(errors='replace')[-2000:]}")
            time.sleep(0.2)
    yield url, root
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def page(server):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1500, "height": 1000})
        errors = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(server[0])
        pg.errors = errors
        yield pg
        browser.close()


def shot(page, name):
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


# Waits return as soon as the page shows the text, so generous limits cost nothing on an idle
# machine; a 2-core machine that is also training needs them (a t-SNE refit takes over 30 s
# with two training runs on both cores).
UI_TIMEOUT = 40_000            # a callback's redraw
FIT_TIMEOUT = 120_000          # a projection fitted in the background (t-SNE, UMAP)


def expect_text(page, selector, text, timeout=UI_TIMEOUT):
    sync_api.expect(page.locator(selector)).to_contain_text(text, timeout=timeout)


def row(page, directory):
    """The browser's row of the recording in <root>/<directory>/."""
    return page.locator(f'#rec-list .rec-btn[title^="{directory}/"]')


def title_of(page, graph_id):
    return page.locator(f"#{graph_id} .gtitle").first


def test_dashboard_in_chromium(page, server):
    url, root = server
    # the browser lists the recordings and says which file it cannot read
    expect_text(page, "#rec-summary", "2 recordings · 1 unreadable")
    expect_text(page, "#alerts", "Cannot read")
    expect_text(page, "#alerts", "broken-run/episode_000.trace.safetensors")
    rows = page.locator("#rec-list .rec-btn")
    assert rows.count() == 3
    # the first recording is picked and drawn
    expect_text(page, "#step-label", "step 0 / 59")
    sync_api.expect(title_of(page, "role-graph")).to_contain_text("PCA", timeout=UI_TIMEOUT)
    expect_text(page, "#progress", "PCA ready")
    shot(page, "01-loaded")

    # pick the unseen-task recording instead (9 agents)
    row(page, "mcrr-mmm-MMM1-s1").click()
    row(page, "mcrr-mmm-MMM-s0").click()
    sync_api.expect(title_of(page, "map-graph")).to_contain_text("9 vs 10 alive", timeout=UI_TIMEOUT)
    assert page.locator("#rec-list .rec-btn.selected").count() == 1

    # move the slider: type a step, then nudge the thumb with the keyboard
    box = page.locator("#step input[type=number]")
    box.fill("40")
    box.press("Enter")
    expect_text(page, "#step-label", "step 40 / 59")
    thumb = page.locator("#step [role=slider]")
    sync_api.expect(thumb).to_have_attribute("aria-valuenow", "40")
    thumb.press("ArrowRight")
    expect_text(page, "#step-label", "step 41 / 59")
    sync_api.expect(title_of(page, "role-graph")).to_contain_text("step 41")
    sync_api.expect(title_of(page, "map-graph")).to_contain_text("step 41")
    # the step line over the time plots follows, placed on each plot's own x axis
    for gid in ("timeline-graph", "attn-heat", "mixer-heat"):
        marker = page.locator(f"#{gid} .step-marker")
        sync_api.expect(marker).to_have_attribute("data-step", "41")
        assert marker.is_visible()
    left = page.eval_on_selector("#attn-heat .step-marker", "m => parseFloat(m.style.left)")
    tick = page.eval_on_selector("#attn-heat .js-plotly-plot", "gd => gd._fullLayout.xaxis._offset + gd._fullLayout.xaxis.l2p(41)")
    assert abs(left - tick) < 1
    # nine agents are drawn in the role plot at this step (one text label per agent)
    labels = page.locator("#role-graph .scatterlayer .textpoint")
    sync_api.expect(labels).to_have_count(9, timeout=UI_TIMEOUT)
    shot(page, "02-step-41")

    # switch projection to t-SNE: progress in the page, then the fitted view
    page.locator("#method label", has_text="t-SNE").click()
    expect_text(page, "#progress", "t-SNE", timeout=UI_TIMEOUT)
    expect_text(page, "#progress", "t-SNE ready", timeout=FIT_TIMEOUT)
    sync_api.expect(title_of(page, "role-graph")).to_contain_text("t-SNE of role · step 41", timeout=UI_TIMEOUT)
    shot(page, "03-tsne")

    # the attention inspector follows the chosen agent
    page.locator("#agent").click()
    page.get_by_role("option", name="agent 3 (marine)").click()
    sync_api.expect(title_of(page, "attn-heat")).to_contain_text("agent 3 (marine)", timeout=UI_TIMEOUT)
    sync_api.expect(title_of(page, "attn-bars")).to_contain_text("At step 41 · agent 3 (marine)")
    sync_api.expect(title_of(page, "mixer-heat")).to_contain_text("agent 3 (marine)")
    ticks = {t.text_content() for t in page.locator("#attn-heat .ytick text").all()}
    assert "ally 0 (marauder)" in ticks and "enemy 0 (marauder)" in ticks and "ally 3 (marine)" not in ticks
    page.locator("#attn-heat").scroll_into_view_if_needed()
    shot(page, "04-attention-agent-3")

    # play advances the step; pause stops it
    page.locator("#play").click()
    page.wait_for_timeout(1500)
    page.locator("#play").click()
    label = page.locator("#step-label").inner_text()
    assert label != "step 41 / 59", label

    # Figure 3 is one click away; the cross-task view projects both recordings together
    page.locator("#tabs .tab", has_text="Figure 3").click()
    sync_api.expect(page.locator("#fig3-graph .annotation-text").first).to_contain_text("(a) early", timeout=UI_TIMEOUT)
    shot(page, "05-figure3")
    row(page, "mcrr-mmm-MMM-s0").click()
    page.locator("#tabs .tab", has_text="Cross-task").click()
    sync_api.expect(title_of(page, "compare-graph")).to_contain_text("2 recordings", timeout=FIT_TIMEOUT)
    shot(page, "06-compare")

    # a replay that starts now appears without a restart, and the view follows it as it grows
    live = write_recording(root, checkpoint="mcrr-live", task="MMM", seed=5, n_steps=30, status="running")
    expect_text(page, "#rec-summary", "3 recordings", timeout=UI_TIMEOUT)
    expect_text(page, "#live-badge", "1 live")
    page.locator("#tabs .tab", has_text="Episode").click()
    row(page, "mcrr-live-MMM-s5").click()
    row(page, "mcrr-mmm-MMM-s0").click()
    row(page, "mcrr-mmm-MMM1-s1").click()
    expect_text(page, "#step-label", "step 29 / 29", timeout=UI_TIMEOUT)
    save_trace(make_trace(checkpoint="mcrr-live", task="MMM", seed=5, n_steps=50, status="running"), live)
    expect_text(page, "#step-label", "step 49 / 49", timeout=UI_TIMEOUT)
    # t-SNE refits the grown recording in the background (the previous fit is drawn meanwhile)
    sync_api.expect(title_of(page, "role-graph")).to_contain_text("step 49", timeout=FIT_TIMEOUT)
    expect_text(page, "#step-info", "live")
    shot(page, "07-live")
    assert page.errors == [], page.errors
