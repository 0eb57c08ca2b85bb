"""The dashboard end to end in a real headless Chromium (Debian's /usr/bin/chromium).

The app runs in a subprocess on a free 127.0.0.1 port over a temporary recordings folder of
synthetic traces (and one damaged file); Playwright drives the page like a researcher: pick a
recording, move the slider, switch projection, play, inspect an agent's attention, open the
Figure 3 and comparison tabs. Screenshots land in test-artifacts/dashboard/.
"""

import re
from pathlib import Path

import pytest

from mcrr_core.replay.trace import save_trace
from viz_app.browser_harness import CHROMIUM
from viz_app.browser_harness import CHROMIUM_ARGS as ARGS
from viz_app.dashboard_browser_bench import free_port, start_server, stop_server
from viz_app.synthetic_traces import make_trace, write_recording

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts" / "dashboard"

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed (apt-get install -y chromium)"
)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("recordings")
    write_recording(root, task="MMM", task_kind="source", seed=0, n_steps=60)
    write_recording(
        root,
        task="MMM1",
        task_kind="unseen",
        seed=1,
        n_steps=60,
        won=False,
        allies=("marauder",) + ("marine",) * 7 + ("medivac",),
    )
    bad = root / "broken-run" / "episode_000.trace.safetensors"
    bad.parent.mkdir()
    bad.write_bytes(b"\x20\x00\x00\x00\x00\x00\x00\x00{this is not a trace header")
    port = free_port()
    proc = start_server(root, port)  # its log goes to a file, never to a pipe nobody reads
    url = f"http://127.0.0.1:{port}/"
    yield url, root
    stop_server(proc)


@pytest.fixture(scope="module")
def browser():
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def _new_page(browser, url, width=1500, height=1000):
    ctx = browser.new_context(viewport={"width": width, "height": height}, accept_downloads=True)
    pg = ctx.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url)
    pg.errors = errors
    return pg


@pytest.fixture()
def page(browser, server):
    pg = _new_page(browser, server[0])
    yield pg
    pg.context.close()


def shot(page, name):
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


# Waits return as soon as the page shows the text, so generous limits cost nothing on an idle
# machine; a 2-core machine that is also training needs them (a t-SNE refit takes over 30 s
# with two training runs on both cores).
UI_TIMEOUT = 40_000  # a callback's redraw
FIT_TIMEOUT = 300_000  # a projection fitted in the background (t-SNE, UMAP), on a loaded machine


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
    tick = page.eval_on_selector(
        "#attn-heat .js-plotly-plot", "gd => gd._fullLayout.xaxis._offset + gd._fullLayout.xaxis.l2p(41)"
    )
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
    page.get_by_role("option", name="ally 3 (marine)").click()
    sync_api.expect(title_of(page, "attn-heat")).to_contain_text("ally 3 (marine)", timeout=UI_TIMEOUT)
    page.locator("#attn-heat").scroll_into_view_if_needed()  # the bars are drawn while on screen
    sync_api.expect(title_of(page, "attn-bars")).to_contain_text("At step 41 · ally 3 (marine)", timeout=UI_TIMEOUT)
    sync_api.expect(title_of(page, "mixer-heat")).to_contain_text("ally 3 (marine)")
    ticks = {t.text_content() for t in page.locator("#attn-heat .ytick text").all()}
    assert "ally 0 (marauder)" in ticks and "enemy 0 (marauder)" in ticks and "ally 3 (marine)" not in ticks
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


def _rid(root, directory):
    return f"{directory}/episode_000.trace.safetensors"


def _query(page):
    from urllib.parse import parse_qs, urlsplit

    return parse_qs(urlsplit(page.url).query)


def test_a_url_restores_the_view_and_follows_the_user(browser, server):
    url, root = server
    rid = _rid(root, "mcrr-mmm-MMM1-s1")
    pg = _new_page(browser, f"{url}?rec={rid}&step=12&projection=pca&colour=type&agent=3&heads=1&tab=episode&window=3")
    expect_text(pg, "#step-label", "step 12 / 59")
    sync_api.expect(title_of(pg, "attn-heat")).to_contain_text("ally 3 (marine) · head 1", timeout=UI_TIMEOUT)
    sync_api.expect(pg.locator("#colour input[value=type]")).to_be_checked()
    assert pg.locator("#rec-list .rec-btn.selected").count() == 1
    assert pg.locator(f'#rec-list .rec-btn.selected[title="{rid}"]').count() == 1
    # the URL follows what the user does, and a reload restores it
    pg.locator("body").click(position={"x": 3, "y": 3})
    pg.keyboard.press("ArrowRight")
    expect_text(pg, "#step-label", "step 13 / 59")
    pg.locator("#colour label", has_text="agent").click()
    pg.wait_for_function(
        "() => /step=13/.test(location.search) && /colour=agent/.test(location.search)", timeout=UI_TIMEOUT
    )
    q = _query(pg)
    assert q["rec"] == [rid] and q["agent"] == ["3"] and q["heads"] == ["1"] and q["window"] == ["3"]
    pg.reload()
    expect_text(pg, "#step-label", "step 13 / 59")
    sync_api.expect(pg.locator("#colour input[value=agent]")).to_be_checked()
    shot(pg, "10-restored-from-url")
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_a_click_on_the_map_selects_the_agent_in_the_inspector(browser, server):
    url, root = server
    pg = _new_page(browser, f"{url}?rec={_rid(root, 'mcrr-mmm-MMM-s0')}&step=5&agent=0")
    sync_api.expect(title_of(pg, "attn-heat")).to_contain_text("ally 0 (marauder)", timeout=UI_TIMEOUT)
    agents = pg.locator("#map-graph .scatterlayer .trace").filter(has=pg.locator(".textpoint"))
    labels = agents.locator(".textpoint text")
    k = [t.text_content() for t in labels.all()].index("5")
    box = agents.locator(".points path.point").nth(k).bounding_box()
    pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    pg.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    sync_api.expect(title_of(pg, "attn-heat")).to_contain_text("ally 5 (marine)", timeout=UI_TIMEOUT)
    sync_api.expect(pg.locator("#agent")).to_contain_text("ally 5 (marine)")
    # ... and the ring in the role plot and the timeline's row marker follow
    sync_api.expect(pg.locator("#timeline-graph .ytick text", has_text="▶ ally 5 (marine)")).to_have_count(1)
    pg.wait_for_function("() => /agent=5/.test(location.search)", timeout=UI_TIMEOUT)
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_export_parses_as_csv_with_the_expected_columns(browser, server):
    import csv
    import io

    from viz_app.dashboard.selection import CSV_COLUMNS

    url, root = server
    pg = _new_page(browser, f"{url}?rec={_rid(root, 'mcrr-mmm-MMM-s0')}&step=20")
    expect_text(pg, "#step-label", "step 20 / 59")
    # box-select a region of the role plot: the agent-steps are listed, outlined and exported
    plot = pg.locator("#role-graph .nsewdrag").first.bounding_box()
    pg.mouse.move(plot["x"] + 2, plot["y"] + 2)
    pg.mouse.down()
    pg.mouse.move(plot["x"] + plot["width"] - 2, plot["y"] + plot["height"] - 2, steps=8)
    pg.mouse.up()
    expect_text(pg, "#selection-list", "agent-steps selected")
    sync_api.expect(title_of(pg, "timeline-graph")).to_contain_text(
        "selected agent-steps of this recording outlined", timeout=UI_TIMEOUT
    )
    n = int(pg.locator("#selection-list").inner_text().split(" ")[0])
    with pg.expect_download(timeout=UI_TIMEOUT) as dl:
        pg.locator("#export-csv").click()
    text = Path(dl.value.path()).read_text()
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0]) == CSV_COLUMNS and len(rows) == n
    assert all(r["projection"] == "pca" and r["x"] and r["y"] for r in rows)
    assert {r["unit"] for r in rows} <= {
        f"ally {i} ({k})" for i, k in enumerate(["marauder", "marauder"] + ["marine"] * 7 + ["medivac"])
    }
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_a_projection_switch_keeps_the_old_plot_while_fitting(browser, server):
    url, root = server
    write_recording(root, checkpoint="mcrr-fresh", task="MMM", seed=11, n_steps=120)
    rid = _rid(root, "mcrr-fresh-MMM-s11")
    pg = _new_page(browser, f"{url}?rec={rid}&step=30")
    expect_text(pg, "#progress", "PCA ready")
    labels = pg.locator("#role-graph .scatterlayer .textpoint")
    sync_api.expect(labels).to_have_count(10, timeout=UI_TIMEOUT)
    pg.locator("#method label", has_text="t-SNE").click()
    expect_text(pg, "#progress", "showing the PCA fit meanwhile")
    expect_text(pg, "#progress", "iteration")
    # while t-SNE fits, the PCA plot stays drawn (not blanked) and says what is shown
    assert labels.count() == 10
    sync_api.expect(title_of(pg, "role-graph")).to_contain_text("PCA of role", timeout=UI_TIMEOUT)
    note = pg.locator("#role-graph .annotation-text", has_text="t-SNE fitting; PCA shown")
    sync_api.expect(note).to_have_count(1, timeout=UI_TIMEOUT)
    shot(pg, "11-tsne-fitting-pca-shown")
    pg.locator("body").click(position={"x": 3, "y": 3})
    pg.keyboard.press("ArrowRight")  # the views keep working meanwhile
    expect_text(pg, "#step-label", "step 31 / 119")
    expect_text(pg, "#progress", "t-SNE ready", timeout=FIT_TIMEOUT)
    sync_api.expect(title_of(pg, "role-graph")).to_contain_text("t-SNE of role · step 31", timeout=UI_TIMEOUT)
    assert pg.errors == [], pg.errors
    pg.context.close()


def _drawn_points(pg, graph_id, mode):
    """{agent: (x, y)} of the graph's drawn traces with this mode that carry units (agent =
    customdata: the role plot's [step, agent], the map's unit index; the map's enemy-number
    labels carry none)."""
    return pg.evaluate(
        """([id, mode]) => { const gd = document.querySelector('#' + id + ' .js-plotly-plot'); const out = {};
        gd.data.filter(t => t.mode === mode && t.customdata).forEach(t => (t.x || []).forEach((x, k) => {
            const cd = t.customdata[k]; out[Array.isArray(cd) ? cd[1] : cd] = [x, t.y[k]]; }));
        return out; }""",
        [graph_id, mode],
    )


def test_a_step_change_is_drawn_in_the_browser_without_a_server_callback(browser, server):
    """Arrow keys redraw the role plot and the map from the episode's tables the page holds: no
    callback request reaches the server (only the recordings poll may), and the drawn points are
    the server's own figures' points of that step."""
    import numpy as np

    from viz_app.dashboard import figures as fg
    from viz_app.dashboard.data import load_view
    from viz_app.dashboard.projections import ProjectionService

    url, root = server
    rid = _rid(root, "mcrr-mmm-MMM1-s1")
    pg = _new_page(browser, f"{url}?rec={rid}&step=5")
    posts, answered = [], []
    pg.on("request", lambda r: posts.append(r.post_data_json["output"]) if r.method == "POST" else None)
    triggers = []  # what each callback request says changed (Dash's changedPropIds)
    pg.on("request", lambda r: triggers.append(r.post_data_json.get("changedPropIds")) if r.method == "POST" else None)
    pg.on(
        "response",
        lambda r: answered.append(r.request.post_data_json["output"]) if r.request.method == "POST" else None,
    )
    expect_text(pg, "#step-label", "step 5 / 59")
    expect_text(pg, "#progress", "PCA ready")
    # the tables arrive after the page's first view; wait until both are there and drawn
    for _ in range(200):
        if any("episode-data" in o for o in answered) and any("agent-data" in o for o in answered):
            break
        pg.wait_for_timeout(100)
    else:
        raise AssertionError(f"the per-step tables never came: {answered}")
    quiet = 0  # and until the load-time callbacks are all answered (the Roles tab's waits for the tables)
    for _ in range(400):
        if quiet >= 10:
            break
        n = len(posts)
        pg.wait_for_timeout(100)
        quiet = quiet + 1 if len(posts) == n and len(answered) >= len(posts) else 0
    before = len(posts)
    pg.locator("#step [role=slider]").focus()
    for k in range(6, 12):
        pg.keyboard.press("ArrowRight")
        sync_api.expect(title_of(pg, "role-graph")).to_have_text(re.compile(rf"step {k}$"), timeout=UI_TIMEOUT)
        sync_api.expect(title_of(pg, "map-graph")).to_contain_text(f"step {k} ", timeout=UI_TIMEOUT)
    expect_text(pg, "#step-label", "step 11 / 59")
    # no request for the step: only the recordings poll (and what a growing live recording of
    # another test asks for) may reach the server meanwhile
    assert [t for t in triggers[before:] if any(str(x).startswith("step.") for x in t or [])] == []
    # the points drawn are the step's: the server's role figure and map of step 11
    view = load_view(root / rid)
    proj = ProjectionService().wait(root, [rid], "pca").projection
    coords = proj.for_id(rid)
    want = {}
    for t in fg.role_figure(view, coords, 11, "cluster", 8, extent=proj.extent)["data"]:
        if t["mode"] == "markers+text":
            want.update({int(cd[1]): (x, y) for cd, x, y in zip(t["customdata"], t["x"], t["y"])})
    got = _drawn_points(pg, "role-graph", "markers+text")
    assert sorted(map(int, got)) == sorted(want) == list(range(view.N))
    np.testing.assert_allclose([got[str(i)] for i in sorted(want)], [want[i] for i in sorted(want)], atol=1e-3)
    units = _drawn_points(pg, "map-graph", "markers+text")  # the agents on the map
    alive = np.nonzero(view.alive[11, : view.N])[0]
    assert sorted(map(int, units)) == alive.tolist()
    np.testing.assert_allclose([units[str(u)] for u in alive], view.pos[11, alive], atol=1e-2)
    # the bars below the fold are drawn when scrolled into view, at the step shown
    pg.locator("#attn-bars").scroll_into_view_if_needed()
    sync_api.expect(title_of(pg, "attn-bars")).to_contain_text("At step 11 ·", timeout=UI_TIMEOUT)
    sync_api.expect(title_of(pg, "mixer-bars")).to_contain_text("Mixer at step 11 ·", timeout=UI_TIMEOUT)
    assert [t for t in triggers[before:] if any(str(x).startswith("step.") for x in t or [])] == []
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_page_wide_keys(browser, server):
    url, root = server
    first = _rid(root, "mcrr-mmm-MMM-s0")
    pg = _new_page(browser, f"{url}?rec={first}&step=10", width=1280, height=800)
    expect_text(pg, "#step-label", "step 10 / 59")
    # focus on a button: arrows step, space plays instead of pressing the button
    pg.locator("#export-csv").focus()
    pg.keyboard.press("ArrowRight")
    expect_text(pg, "#step-label", "step 11 / 59")
    pg.keyboard.press("ArrowLeft")
    pg.keyboard.press("ArrowLeft")
    expect_text(pg, "#step-label", "step 9 / 59")
    downloads = []
    pg.on("download", lambda d: downloads.append(d))
    pg.locator("#export-csv").focus()
    pg.keyboard.press(" ")
    sync_api.expect(pg.locator("#play")).to_have_class("play-btn playing", timeout=UI_TIMEOUT)
    pg.wait_for_timeout(1200)
    pg.keyboard.press(" ")
    assert downloads == []  # the focused export button was not pressed
    sync_api.expect(pg.locator("#play")).to_have_class("play-btn", timeout=UI_TIMEOUT)
    assert int(pg.locator("#step-label").inner_text().split()[1]) > 9  # it played
    # a text field keeps its keys: typing in the step box does not step or play
    stopped, settled = None, pg.locator("#step-label").inner_text()
    while stopped != settled:  # steps asked for before the pause may still be drawn
        stopped = settled
        pg.wait_for_timeout(800)
        settled = pg.locator("#step-label").inner_text()
    box = pg.locator("#step input[type=number]")
    box.focus()
    pg.keyboard.press("ArrowRight")
    pg.keyboard.press(" ")
    pg.wait_for_timeout(800)
    assert pg.locator("#step-label").inner_text() == stopped
    sync_api.expect(pg.locator("#play")).to_have_class("play-btn")
    # ] and [: next / previous recording
    pg.locator("body").click(position={"x": 3, "y": 3})
    ids = [b.get_attribute("title") for b in pg.locator("#rec-list .rec-btn:not([disabled])").all()]
    k = ids.index(first)
    pg.keyboard.press("]")
    sync_api.expect(pg.locator(f'#rec-list .rec-btn.selected[title="{ids[(k + 1) % len(ids)]}"]')).to_have_count(
        1, timeout=UI_TIMEOUT
    )
    pg.keyboard.press("[")
    sync_api.expect(pg.locator(f'#rec-list .rec-btn.selected[title="{first}"]')).to_have_count(1, timeout=UI_TIMEOUT)
    assert pg.locator("#rec-list .rec-btn.selected").count() == 1
    shot(pg, "12-keys-1280x800")
    assert pg.errors == [], pg.errors
    pg.context.close()


def _mmm_page_at(browser, server, step: int, query: str = ""):
    """A 1280x800 page on the MMM source recording at `step`, once that step is drawn."""
    url, root = server
    pg = _new_page(browser, f"{url}?rec={_rid(root, 'mcrr-mmm-MMM-s0')}&step={step}{query}", width=1280, height=800)
    expect_text(pg, "#step-label", f"step {step} / 59")
    return pg


def test_a_step_typed_after_arrow_keys_stays(browser, server):
    """The arrow keys' target is void once the step moves by other means: an ArrowLeft at step 0
    (nothing to do) and then a typed step must leave the typed step on screen."""
    pg = _mmm_page_at(browser, server, 1)
    pg.locator("#export-csv").focus()
    pg.keyboard.press("ArrowLeft")
    expect_text(pg, "#step-label", "step 0 / 59")
    pg.keyboard.press("ArrowLeft")  # already at 0
    pg.wait_for_timeout(300)
    box = pg.locator("#step input[type=number]")
    box.fill("7")
    box.press("Enter")
    expect_text(pg, "#step-label", "step 7 / 59")
    pg.wait_for_timeout(1500)
    assert pg.locator("#step-label").inner_text() == "step 7 / 59"
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_the_step_marker_is_drawn_on_load_and_after_a_tab_switch(browser, server):
    pg = _mmm_page_at(browser, server, 10, "&agent=3")
    for _ in range(2):
        marked = pg.locator("#timeline-graph .ytick text", has_text="▶")  # the inspected agent's row
        sync_api.expect(marked).to_have_count(1, timeout=UI_TIMEOUT)
        sync_api.expect(marked).to_have_text("▶ ally 3 (marine)")
        for gid in ("timeline-graph", "attn-heat", "mixer-heat"):
            marker = pg.locator(f"#{gid} .step-marker")
            sync_api.expect(marker).to_have_attribute("data-step", "10", timeout=UI_TIMEOUT)
            sync_api.expect(marker).to_be_visible(timeout=UI_TIMEOUT)
        pg.locator("#tabs .tab", has_text="Figure 3").click()
        sync_api.expect(pg.locator("#fig3-graph .js-plotly-plot")).to_have_count(1, timeout=UI_TIMEOUT)
        pg.locator("#tabs .tab", has_text="Episode").click()
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_an_open_dropdown_keeps_its_keys(browser, server):
    pg = _mmm_page_at(browser, server, 5)
    for dropdown in ("#focus", "#agent"):
        pg.locator(dropdown).click()
        sync_api.expect(pg.locator(".dash-dropdown-content")).to_have_count(1, timeout=UI_TIMEOUT)
        for key in ("ArrowRight", "ArrowLeft", "ArrowRight", "]"):
            pg.keyboard.press(key)
        pg.wait_for_timeout(800)
        assert pg.locator("#step-label").inner_text() == "step 5 / 59", dropdown
        assert pg.locator("#rec-list .rec-btn.selected").count() == 1
        sync_api.expect(pg.locator("#play")).to_have_class("play-btn")
        pg.keyboard.press("Escape")
    pg.locator("body").click(position={"x": 3, "y": 3})
    pg.keyboard.press("ArrowRight")  # closed again: the page's keys step
    expect_text(pg, "#step-label", "step 6 / 59")
    assert pg.errors == [], pg.errors
    pg.context.close()


def test_browser_benchmark_short_mode_prints_its_figures():
    import json
    import subprocess
    import sys

    # in its own process: Playwright's sync API cannot nest inside this module's browser
    run = subprocess.run(
        [sys.executable, "-m", "viz_app.dashboard_browser_bench", "--quick", "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    print(run.stdout)
    assert run.returncode == 0, run.stderr[-2000:]
    recs = {r["metric"]: r for r in map(json.loads, (x for x in run.stdout.splitlines() if x.startswith("{")))}
    for name in (
        "first_plot_ms",
        "step_change_p50_ms",
        "step_change_p95_ms",
        "agent_change_ms",
        "held_key_lag_steps",
        "play_steps_per_s",
    ):
        assert name in recs and recs[name]["value"] >= 0 and "ok" in recs[name]  # printed, not judged
