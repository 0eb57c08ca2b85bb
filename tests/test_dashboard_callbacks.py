"""The dashboard's callbacks, called directly on synthetic traces (no browser).

Each view the researcher relies on is checked against the trace it was drawn from: the joint
projection and its cache file, the step views, Figure 3, the cluster timeline, attention
(mean over heads), the map, cross-task projection, live growth, damaged files and path safety.
"""

import json
import os
from types import SimpleNamespace

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np
import pytest
from dash import no_update

from mcrr_core.replay.trace import save_trace
from viz_app.dashboard import app as A
from viz_app.dashboard import data as D
from viz_app.dashboard import figures as fg
from viz_app.dashboard.projections import ProjectionService, cache_path, fit_2d
from viz_app.dashboard.roles_tab import profiles_of
from viz_app.synthetic_traces import MMM_ALLIES, make_trace, unit_label, write_recording, write_sample_root


@pytest.fixture()
def root(tmp_path):
    D.clear_cache()
    paths = write_sample_root(tmp_path)
    return tmp_path, {k: p.relative_to(tmp_path).as_posix() for k, p in paths.items()}


@pytest.fixture()
def service():
    return ProjectionService()


def _version(root_dir, ids):
    return A.selection_version(root_dir, ids, None, None)


def _pca_store(service, root_dir, ids):
    store, _, disabled = A.projection_status(service, root_dir, _version(root_dir, ids), "pca", 0, None)
    assert store["state"] == "ready" and disabled
    return store


def _step(service, root_dir, store, focus, step, colour="cluster", trail=5, agent=0, head="mean", opts=("attention",)):
    return A.step_views(service, root_dir, step, store, focus, colour, trail, agent, head, list(opts))


def _trace(name, fig):
    return [d for d in fig["data"] if d.get("name") == name]


def _row_ids(rows):
    return [r.id["rid"] for r in rows]


def test_recording_list_reads_headers_and_picks_the_first(root):
    root_dir, ids = root
    rows, sig, errors, summary, badge, selected = A.refresh_recordings(root_dir, 0, [], None)
    assert _row_ids(rows) == sorted(ids.values())
    assert summary.startswith("3 recordings") and errors == [] and badge == []
    assert selected == [sorted(ids.values())[0]]
    assert [r.className for r in rows] == ["rec-btn selected", "rec-btn", "rec-btn"]
    info = {r.id: r for r in D.scan_recordings(root_dir)}
    r = info[ids["unseen"]]
    assert (r.checkpoint, r.task, r.task_kind, r.series, r.episode, r.won, r.length, r.status) == (
        "mcrr-mmm",
        "MMM1",
        "unseen",
        "MMM",
        0,
        False,
        150,
        "complete",
    )
    assert r.ret == pytest.approx(D.load_trace(root_dir / ids["unseen"]).header["return"])
    text = str(rows[2].children)
    assert "MMM1" in text and "unseen" in text and "150" in text and f"{r.ret:.2f}" in text
    # an unchanged folder costs nothing downstream
    assert A.refresh_recordings(root_dir, 1, selected, sig) == (no_update,) * 6
    # a new recording appears without a restart; the selection is kept
    write_recording(root_dir, task="MMM", seed=7)
    rows2, sig2, *_, sel2 = A.refresh_recordings(root_dir, 2, selected, sig)
    assert len(rows2) == 4 and sig2 != sig and sel2 is no_update
    assert [r.className for r in rows2].count("rec-btn selected") == 1


def test_clicking_rows_selects_and_deselects(root):
    root_dir, ids = root
    sel = A.toggle_recording(root_dir, ids["unseen"], [ids["source"]])
    assert sel == [ids["source"], ids["unseen"]]
    assert A.toggle_recording(root_dir, ids["source"], sel) == [ids["unseen"]]
    assert A.toggle_recording(root_dir, "../../etc/passwd", sel) is no_update
    assert A.mark_rows(
        [ids["unseen"]], [{"type": A.ROW, "rid": ids["source"]}, {"type": A.ROW, "rid": ids["unseen"]}]
    ) == ["rec-btn", "rec-btn selected"]


def test_pca_projection_is_one_fit_over_all_steps_and_reuses_its_cache_file(root, service):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    proj = service.get(store["shown"])
    view = D.load_view(root_dir / ids["source"])
    coords = proj.for_id(ids["source"])
    assert coords.shape == (150, 10, 2)
    np.testing.assert_allclose(
        coords.reshape(-1, 2), fit_2d(view.points.reshape(-1, view.points.shape[-1]), "pca"), atol=1e-4
    )
    cache = cache_path(root_dir / ids["source"], "pca", store["key"])
    assert cache.is_file() and cache.name.startswith("episode_000.trace.safetensors.proj-pca-")
    # a fresh service (a restarted dashboard) loads the cache file instead of fitting
    fresh = ProjectionService()
    st = fresh.request(root_dir, [ids["source"]], "pca")
    assert st.state == "ready" and st.projection.source == "disk cache"
    np.testing.assert_array_equal(st.projection.for_id(ids["source"]), coords)
    # the cache is keyed by the trace's mtime: re-writing the trace gives a new key and file
    save_trace(make_trace(seed=0), root_dir / ids["source"])
    os.utime(root_dir / ids["source"], ns=(cache.stat().st_mtime_ns + 10**9,) * 2)
    st2 = fresh.request(root_dir, [ids["source"]], "pca")
    assert st2.key != store["key"] and st2.projection.source == "fitted"


def test_tsne_runs_in_the_background_with_progress(tmp_path, service):
    D.clear_cache()
    rid = write_recording(tmp_path, n_steps=24, seed=3).relative_to(tmp_path).as_posix()
    version = _version(tmp_path, [rid])
    store, progress, disabled = A.projection_status(service, tmp_path, version, "tsne", 0, None)
    if store["state"] != "ready":  # the fit is on another thread; the page polls
        assert not disabled and store["state"] in ("running", "queued")
        assert "t-SNE" in str(progress)
        st = service.wait(tmp_path, [rid], "tsne", timeout=60)
        assert st.state == "ready", st.error
        store, progress, disabled = A.projection_status(service, tmp_path, version, "tsne", 1, store)
    assert store["state"] == "ready" and disabled and "t-SNE ready" in str(progress)
    assert service.get(store["shown"]).for_id(rid).shape == (24, 10, 2)
    assert cache_path(tmp_path / rid, "tsne", store["key"]).is_file()


def test_time_left_is_timed_from_the_first_iteration(service, monkeypatch):
    """The neighbour search before t-SNE's first iteration does not inflate the time left: the
    rate is iterations per second since the first progress report."""
    from viz_app.dashboard import projections as P

    clock = [100.0]
    monkeypatch.setattr(P, "time", SimpleNamespace(monotonic=lambda: clock[0]))  # this module's clock only
    job = P._Job(key="k", family=("tsne", ()))
    job.state, job.fit_started = "running", 100.0
    job.first_report, job.iterations = (130.0, 10), (10, 500)  # 30 s of neighbour search
    clock[0] = 140.0
    job.iterations = (110, 500)  # 100 iterations in 10 s -> 390 left take 39 s
    with service._lock:
        st = service._job_status(job, "tsne", ())
    assert st.eta == pytest.approx(39.0)


def test_umap_compilation_is_announced_only_before_numba_has_compiled_it(tmp_path, monkeypatch):
    import importlib.util

    from numba.core.caching import _CacheLocator

    from viz_app.dashboard.projections import umap_compiled

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not umap_compiled()
    sub = tmp_path / _CacheLocator.get_suitable_cache_subpath(importlib.util.find_spec("umap").origin)
    sub.mkdir()
    (sub / "umap_.fuzzy_simplicial_set-1.py311.nbi").write_bytes(b"")
    assert umap_compiled()


def test_step_change_updates_role_scatter_map_and_labels(root, service):
    root_dir, ids = root
    focus = ids["source"]
    store = _pca_store(service, root_dir, [focus])
    view = D.load_view(root_dir / focus)
    coords = service.get(store["shown"]).for_id(focus)
    out = _step(service, root_dir, store, focus, 60, trail=5)
    role, map_fig, bars, mbars, label, info = out
    assert label == "step 60 / 149"
    # Q_tot beside the discounted return the episode got from this step on
    to_go = float(sum(0.99**k * r for k, r in enumerate(view.reward[60:].astype(np.float64))))
    assert f"Q_tot {view.q_tot[60]:.2f} (discounted return to go {to_go:.2f})" in info[0]
    current = [d for d in role["data"] if d.get("mode") == "markers+text"]
    assert sum(len(d["x"]) for d in current) == view.N
    xs = np.concatenate([d["x"] for d in current])
    assert set(np.round(xs, 5)) == set(np.round(coords[60, :, 0], 5))
    trail = [d for d in role["data"] if d.get("name") == "trail" and d["mode"] == "markers"][0]
    assert len(trail["x"]) == 5 * view.N
    assert "step 60" in role["layout"]["title"]["text"]
    assert role["layout"]["xaxis"]["range"] == [
        service.get(store["shown"]).extent[0],
        service.get(store["shown"]).extent[1],
    ]
    # the time plots do not depend on the step: their step line is placed in the browser
    for fig in A.episode_views(root_dir, focus, 0, "mean", None):  # only the death shading, no step line
        assert all(s["type"] == "rect" for s in fig["layout"].get("shapes", []))
    js = (A.ASSETS / "step_marker.js").read_text()
    assert "mcrrMarkStep" in js and all(g in js for g in ("timeline-graph", "attn-heat", "mixer-heat"))
    # hovering a point names agent, unit type, step and cluster (its id and its profile name)
    hover = current[0]["hovertext"][0]
    c = int(view.cluster[60, current[0]["customdata"][0][1]])
    assert "ally " in hover and "step 60" in hover and f"role {c} · {view.role_names[c]}" in hover
    assert any(t in hover for t in ("marine", "marauder", "medivac"))
    # the step is clamped to the episode
    assert _step(service, root_dir, store, focus, 10_000)[4] == "step 149 / 149"


@pytest.mark.parametrize(
    "mode,expected",
    [
        ("cluster", None),  # the role profiles' names: "0 front-line focus fire", ..., "dead"
        ("type", {"marauder", "marine", "medivac"}),
        ("agent", {unit_label(0, i, kind) for i, kind in enumerate(MMM_ALLIES)}),  # one name per unit everywhere
        ("alive", {"alive", "dead"}),
    ],
)
def test_colour_modes(root, service, mode, expected):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    role = _step(service, root_dir, store, ids["source"], 149, colour=mode, trail=0)[0]
    names = {d["name"] for d in role["data"] if d.get("mode") == "markers+text"}
    view = D.load_view(root_dir / ids["source"])
    want = set(fg.categories(view, np.full(view.N, 149), np.arange(view.N), mode)[0])
    if expected is None:
        expected = {f"{k} {view.role_names[k]}" for k in range(view.n_clusters)} | {"dead"}
    assert names == want and names <= expected


def test_figure3_has_early_middle_late_panels(root, service):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    fig = A.figure3_view(service, root_dir, store, ids["source"], "cluster")
    lay = fig["layout"]
    assert {"xaxis", "xaxis2", "xaxis3"} <= set(lay)
    texts = [a["text"] for a in lay["annotations"]]
    assert texts[0].startswith("(a) early") and texts[1].startswith("(b) middle") and texts[2].startswith("(c) late")
    assert lay["xaxis"]["range"] == lay["xaxis3"]["range"]  # one projection: panels are comparable
    stages = fg.stage_steps(150)
    assert stages[0][1] == 0 and stages[-1][2] == 149
    view = D.load_view(root_dir / ids["source"])
    shown = [s[3] for s in fg.stage_steps(view.T, view.agent_alive.sum(axis=1))]
    numbered = [d for d in fig["data"] if d.get("name") == "agent numbers"]
    # numbers only for the agents alive at each panel's step (the dead keep their faint points),
    # each once (agents on one spot share a label "0,3,5")
    for d, t in zip(numbered, shown):
        listed = sorted(int(n) for text in d["text"] for n in text.split(","))
        assert listed == [int(i) for i in np.nonzero(view.agent_alive[t])[0]]
    assert any(s["type"] == "circle" for s in lay["shapes"])
    # no circle is wider than 30% of the panel
    span = min(lay["xaxis"]["range"][1] - lay["xaxis"]["range"][0], lay["yaxis"]["range"][1] - lay["yaxis"]["range"][0])
    assert all(s["x1"] - s["x0"] <= 0.6 * span + 1e-9 for s in lay["shapes"])


def test_figure3_late_panel_shows_the_last_step_with_the_most_agents_alive():
    n_alive = np.array([10] * 60 + [9] * 20 + [8] * 10 + [3] * 10)  # T = 100; late third = steps 66..99
    name, lo, hi, shown = fg.stage_steps(100, n_alive)[2]
    assert (name, lo, hi) == ("late", 66, 99) and shown == 79  # the last step with 9 alive
    assert fg.stage_steps(100)[2][3] == 99  # without alive counts: the last step


def test_cluster_timeline_shows_labels_and_quality(root, service):
    root_dir, ids = root
    view = D.load_view(root_dir / ids["source"])
    timeline, _, _ = A.episode_views(root_dir, ids["source"], 0, "mean", None)
    heat, quality = timeline["data"]
    z = np.asarray(heat["z"])
    assert z.shape == (view.N, view.T)
    np.testing.assert_array_equal(np.floor(z - 1.5).astype(int), view.cluster.T)
    assert (np.floor(z - 1.5) == -1).any()  # dead agents are drawn as such
    q = np.array([np.nan if v is None else v for v in quality["y"]], dtype=float)
    np.testing.assert_allclose(q, view.quality, equal_nan=True)


def test_attention_inspector_values_are_the_mean_over_heads(root, service):
    root_dir, ids = root
    agent = 3
    view = D.load_view(root_dir / ids["source"])
    raw = D.load_trace(root_dir / ids["source"]).arrays["entity_attention"]
    _, heat, mixer = A.episode_views(root_dir, ids["source"], agent, "mean", None)
    np.testing.assert_allclose(np.asarray(heat["data"][0]["z"]), raw[:, agent].mean(axis=1).T, rtol=1e-6)
    assert heat["data"][0]["y"] == view.header["entity_names"][agent]
    assert "ally 3 (marine)" in heat["layout"]["title"]["text"]
    store = _pca_store(service, root_dir, [ids["source"]])
    bars = _step(service, root_dir, store, ids["source"], 77, agent=agent)[2]
    np.testing.assert_allclose(bars["data"][0]["x"], raw[77, agent].mean(axis=0), rtol=1e-6)
    # one head, and all heads side by side
    one = _step(service, root_dir, store, ids["source"], 77, agent=agent, head="2")[2]
    np.testing.assert_allclose(one["data"][0]["x"], raw[77, agent, 2])
    allh = _step(service, root_dir, store, ids["source"], 77, agent=agent, head="all")[2]
    assert len(allh["data"]) == raw.shape[2]
    # "all heads" changes the heatmap too: one panel per head, each that head's weights
    heads = A.episode_views(root_dir, ids["source"], agent, "all", None)[1]
    assert len(heads["data"]) == raw.shape[2] and "each of 4 heads" in heads["layout"]["title"]["text"]
    for h, d in enumerate(heads["data"]):
        np.testing.assert_allclose(np.asarray(d["z"]), raw[:, agent, h].T)
        assert d["xaxis"] == ("x" if h == 0 else f"x{h + 1}")
    assert "mean over" not in heads["layout"]["title"]["text"]
    # the bars' legend sits above the plot, clear of the axis title below it
    assert allh["layout"]["legend"]["yanchor"] == "bottom" and allh["layout"]["legend"]["y"] >= 1.0


def test_mixer_attention(root, service):
    root_dir, ids = root
    raw = D.load_trace(root_dir / ids["source"])
    _, _, mixer = A.episode_views(root_dir, ids["source"], 5, "mean", None)
    np.testing.assert_allclose(np.asarray(mixer["data"][0]["z"]), raw.mixer_attention[:, 5].T)
    assert mixer["data"][0]["y"] == raw.header["mixer_token_names"]
    store = _pca_store(service, root_dir, [ids["source"]])
    mbars = _step(service, root_dir, store, ids["source"], 12, agent=5)[3]
    np.testing.assert_allclose(mbars["data"][0]["x"], raw.mixer_attention[12, 5])
    assert mbars["data"][0]["y"] == raw.header["mixer_token_names"]


def test_map_view_hides_the_dead_and_draws_attacks_and_attention(root, service):
    root_dir, ids = root
    focus = ids["source"]
    store = _pca_store(service, root_dir, [focus])
    view = D.load_view(root_dir / focus)
    t = 120
    alive = view.alive[t]
    m = _step(service, root_dir, store, focus, t, agent=int(np.nonzero(alive[: view.N])[0][0]))[1]
    agents, enemies = _trace("agents", m)[0], _trace("enemies", m)
    assert len(agents["x"]) == int(alive[: view.N].sum())
    assert sum(len(e["x"]) for e in enemies) == int(alive[view.N :].sum())
    np.testing.assert_allclose(sorted(agents["x"]), sorted(view.pos[t, : view.N][alive[: view.N], 0]))
    assert _trace("ally attacks", m) or _trace("heals", m)
    assert [d for d in m["data"] if d.get("name") == "attention"]
    assert "hp " in agents["hovertext"][0]
    # faded instead of hidden
    m2 = A.step_views(service, root_dir, t, store, focus, "cluster", 0, 0, "mean", ["dead"])[1]
    assert len(_trace("agents", m2)[0]["x"]) == view.N
    assert not [d for d in m2["data"] if d.get("name") == "attention"]


def test_cross_task_joint_projection(root, service):
    root_dir, ids = root
    sel = [ids["source"], ids["unseen"]]
    version = _version(root_dir, sel)
    store, _, _ = A.projection_status(service, root_dir, version, "pca", 0, None)
    proj = service.get(store["shown"])
    assert proj.ids == tuple(sel)
    assert proj.for_id(ids["source"]).shape == (150, 10, 2) and proj.for_id(ids["unseen"]).shape == (150, 9, 2)
    fig = A.compare_view(service, root_dir, store, "task", [])
    assert len(fig["data"]) == 2 and {len(d["x"]) for d in fig["data"]} == {1500, 1350}
    assert any("MMM1" in d["name"] for d in fig["data"]) and "2 recordings" in fig["layout"]["title"]["text"]
    by_cluster = A.compare_view(service, root_dir, store, "cluster", ["alive"])
    assert len(by_cluster["data"]) >= 4 and all("dead" not in d["name"] for d in by_cluster["data"])
    # the focus recording is drawn in the joint space
    role = _step(service, root_dir, store, ids["unseen"], 10)[0]
    assert sum(len(d["x"]) for d in role["data"] if d.get("mode") == "markers+text") == 9
    opts, value = A.focus_options(root_dir, version, ids["unseen"])
    assert value == ids["unseen"] and len(opts) == 2


def test_live_trace_is_reread_and_the_view_grows(tmp_path, service):
    D.clear_cache()
    path = write_recording(tmp_path, n_steps=60, status="running", seed=4)
    rid = path.relative_to(tmp_path).as_posix()
    rows, sig, _, _, badge, sel = A.refresh_recordings(tmp_path, 0, [], None)
    assert sel == [rid] and "1 live" in str(badge)
    version = A.selection_version(tmp_path, sel, sig, None)
    meta = A.focus_meta(tmp_path, rid, version, 10, ["follow"], None, None)
    assert meta[0] == 59 and meta[2] == 59  # following the live recording to its last step
    store, _, _ = A.projection_status(service, tmp_path, version, "pca", 0, None)
    assert not cache_path(path, "pca", store["key"]).exists()  # a running trace is cached in memory only
    # the replay writes more steps
    old = path.stat().st_mtime_ns
    save_trace(make_trace(n_steps=100, status="running", seed=4), path)
    if path.stat().st_mtime_ns == old:
        os.utime(path, ns=(old + 10**9, old + 10**9))
    rows2, sig2, *_ = A.refresh_recordings(tmp_path, 1, sel, sig)
    assert sig2 != sig
    version2 = A.selection_version(tmp_path, sel, sig2, version)
    assert version2 is not no_update and version2 != version
    meta2 = A.focus_meta(tmp_path, rid, version2, 59, ["follow"], 0, "mean")
    assert meta2[0] == 99 and meta2[2] == 99
    store2, _, _ = A.projection_status(service, tmp_path, version2, "pca", 1, store)
    assert store2["key"] != store["key"]
    out = _step(service, tmp_path, store2, rid, 99)
    assert out[4] == "step 99 / 99" and "live" in str(out[5])
    timeline = A.episode_views(tmp_path, rid, 0, "mean", version2)[0]
    assert np.asarray(timeline["data"][0]["z"]).shape == (10, 100)


def test_live_trace_that_restarts_shorter_is_drawn_with_the_longer_fit(tmp_path, service):
    """A live replay re-records its episode at the same path: the trace shrinks (100 -> 40 steps)
    while the page still holds the fit of the 100-step version. Figure 3 and the role plot
    draw the first 40 steps of that fit (and say it is being refitted) instead of failing."""
    D.clear_cache()
    path = write_recording(tmp_path, n_steps=100, status="running", seed=4)
    rid = path.relative_to(tmp_path).as_posix()
    _, sig, *_ = A.refresh_recordings(tmp_path, 0, [], None)
    store = _pca_store(service, tmp_path, [rid])
    assert service.get(store["shown"]).for_id(rid).shape[0] == 100
    old = path.stat().st_mtime_ns
    save_trace(make_trace(n_steps=40, status="running", seed=5), path)
    if path.stat().st_mtime_ns == old:
        os.utime(path, ns=(old + 10**9, old + 10**9))
    fig3 = A.figure3_view(service, tmp_path, store, rid, "cluster")
    panels = [d for d in fig3["data"] if d.get("mode") == "markers+text"]
    assert panels and all(len(d["x"]) > 0 for d in panels)
    out = _step(service, tmp_path, store, rid, 39)
    assert out[4] == "step 39 / 39"
    notes = [a["text"] for a in out[0]["layout"].get("annotations", [])]
    assert any("earlier version" in n and "refitting" in n for n in notes), notes


def test_damaged_trace_is_reported_while_others_still_work(root, service):
    root_dir, ids = root
    bad = root_dir / "broken-s0" / "episode_000.trace.safetensors"
    bad.parent.mkdir()
    bad.write_bytes(b"\x20\x00\x00\x00\x00\x00\x00\x00{not json")
    foreign = root_dir / "foreign" / "episode_000.trace.safetensors"
    foreign.parent.mkdir()
    foreign.write_bytes(b"PK\x03\x04 a zip file, not a trace")
    rows, sig, errors, summary, _, selected = A.refresh_recordings(root_dir, 0, [], None)
    assert len(rows) == 5 and "2 unreadable" in summary
    bad_rows = [r for r in rows if getattr(r, "disabled", False)]
    assert set(_row_ids(bad_rows)) == {
        "broken-s0/episode_000.trace.safetensors",
        "foreign/episode_000.trace.safetensors",
    }
    assert len(errors) == 2 and "broken-s0/episode_000.trace.safetensors" in str(errors)
    assert selected and selected[0] in ids.values()
    # a trace whose arrays are damaged behind a valid header: an error figure, not a crash
    good = root_dir / ids["seed2"]
    data = good.read_bytes()
    good.write_bytes(data[: len(data) // 2])
    D.clear_cache()
    out = _step(service, root_dir, None, ids["seed2"], 3)
    msg = str(out[0]["layout"]["annotations"][0]["text"])
    assert "truncated" in msg and msg.startswith("mcrr-mmm-MMM-s2/episode_000")
    st = service.request(root_dir, [ids["seed2"]], "pca")
    assert st.state == "error" and "truncated" in st.error
    # ... and the other recordings still draw
    store = _pca_store(service, root_dir, [ids["source"]])
    assert _step(service, root_dir, store, ids["source"], 3)[4] == "step 3 / 149"


@pytest.mark.parametrize(
    "rid",
    [
        "../outside/episode_000.trace.safetensors",
        "/etc/passwd",
        "mcrr-mmm-MMM-s0/../../x.trace.safetensors",
        "..",
        "",
        None,
        3,
        "mcrr-mmm-MMM-s0/episode_000.trace.safetensors.proj-pca-0.npz",
    ],
)
def test_path_traversal_is_refused(root, service, rid):
    root_dir, ids = root
    outside = root_dir.parent / "outside" / "episode_000.trace.safetensors"
    outside.parent.mkdir(exist_ok=True)
    save_trace(make_trace(n_steps=5), outside)
    with pytest.raises(D.UnsafePath):
        D.resolve_id(root_dir, rid)
    out = _step(service, root_dir, None, rid, 0)
    if rid:
        assert "refused" in str(out[0]) or "no longer exists" in str(out[0])
    version = A.selection_version(root_dir, [rid], None, None)
    assert version["ids"] == [] and version["errors"]
    assert service.request(root_dir, [rid], "pca").state in ("error", "empty")
    if rid:
        assert A.episode_views(root_dir, rid, 0, "mean", None)[0]["data"] == []


def test_symlink_out_of_the_root_is_refused(root):
    root_dir, ids = root
    outside = root_dir.parent / "elsewhere.trace.safetensors"
    save_trace(make_trace(n_steps=5), outside)
    link = root_dir / "link.trace.safetensors"
    link.symlink_to(outside)
    with pytest.raises(D.UnsafePath):
        D.resolve_id(root_dir, "link.trace.safetensors")
    assert "link.trace.safetensors" not in [r.id for r in D.scan_recordings(root_dir)]


def test_play_and_layout(root):
    root_dir, _ = root
    assert A.toggle_play(0) == (True, "▶ Play", "play-btn")
    assert A.toggle_play(1) == (False, "❚❚ Pause", "play-btn playing")  # playing: the tick runs
    assert A.toggle_play(2) == (True, "▶ Play", "play-btn")  # paused again, whatever the first answer was
    assert A.toggle_play(7)[0] is False and A.toggle_play(None)[0] is True
    app = A.create_app(root_dir)
    assert app.title == "mcrr · role studio" and len(app.callback_map) >= 10


def test_benchmark_runs_and_prints_its_figures(capsys):
    from viz_app import dashboard_bench

    assert dashboard_bench.main(["--steps", "30", "--repeats", "5", "--no-tsne", "--no-umap"]) == 0
    out = capsys.readouterr().out
    import json

    recs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert {r["metric"] for r in recs} == {"first_render_pca_ms", "step_tables_ms"}
    assert all(r["value"] > 0 and "ok" in r for r in recs), recs  # figures printed; judged by the bench, not here


def test_a_replay_that_has_just_started_shows_a_message(tmp_path, service):
    D.clear_cache()
    from mcrr_core.replay.trace import ARRAY_SPECS

    tr = make_trace(n_steps=20, status="running")
    for name, (_, spec) in ARRAY_SPECS.items():  # cut to zero steps (one unit-state row)
        if spec and spec[0] == "T":
            tr.arrays[name] = tr.arrays[name][:0]
        elif spec and spec[0] == "T1":
            tr.arrays[name] = tr.arrays[name][:1]
    tr.header["n_steps"] = 0
    path = save_trace(tr, tmp_path / "run-s0" / "episode_000.trace.safetensors")
    rid = path.relative_to(tmp_path).as_posix()
    version = _version(tmp_path, [rid])
    store, progress, _ = A.projection_status(service, tmp_path, version, "pca", 0, None)
    out = _step(service, tmp_path, store, rid, 0)
    assert "no steps recorded yet" in str(out[0]) and out[4] == "step —"
    assert "no steps recorded yet" in str(A.episode_views(tmp_path, rid, 0, "mean", version)[0])
    # the step view's tables say so too (not None, which would leave the previous episode drawn)
    tables = A.episode_store(service, tmp_path, store, rid, "cluster", 8, [], version)
    assert tables["T"] == 0 and "no steps recorded yet" in str(tables["message"])
    assert A.focus_meta(tmp_path, rid, version, 0, ["follow"], None, None)[0] == 0


def test_a_queued_fit_nobody_waits_for_is_skipped(tmp_path):
    from viz_app.dashboard import projections as P

    svc = ProjectionService()
    job = P._Job(key="k", family=("tsne", ("x",)))
    job.wanted -= 10 * P.ABANDONED_S
    svc._jobs["k"] = job
    svc._run(job, tmp_path, ("x",), [], "tsne")
    assert "k" not in svc._jobs and svc.get("k") is None


def test_a_running_tsne_nobody_asks_about_stops(tmp_path):
    """A t-SNE the page no longer asks about (the user switched projection or recording) stops at
    its next progress report, so the fits that are asked for get the core."""
    import time

    from viz_app.dashboard import projections as P

    rid = write_recording(tmp_path, n_steps=150, seed=4).relative_to(tmp_path).as_posix()
    svc = ProjectionService()
    st = svc.request(tmp_path, [rid], "tsne")
    assert st.state in ("queued", "running")
    with svc._lock:
        job = svc._jobs[st.key]
    deadline = time.monotonic() + 120
    while job.state == "queued" and time.monotonic() < deadline:
        svc.request(tmp_path, [rid], "tsne")  # still wanted while it waits to start
        time.sleep(0.05)
    job.wanted = time.monotonic() - 10 * P.ABANDONED_S  # then nobody asks any more
    while job.finished is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.state == "abandoned" and st.key not in svc._jobs and svc.get(st.key) is None


# ------------------------------------------------------------------ issue 29: a daily instrument
def _layout_values(layout):
    """{component id: its value / data} over the whole layout tree."""
    out = {}

    def walk(c):
        cid = getattr(c, "id", None)
        if isinstance(cid, str):
            for prop in ("value", "data"):
                if hasattr(c, prop) and getattr(c, prop, None) is not None:
                    out[cid] = getattr(c, prop)
        kids = getattr(c, "children", None)
        for k in kids if isinstance(kids, (list, tuple)) else [kids]:
            if hasattr(k, "to_plotly_json"):
                walk(k)

    walk(layout)
    return out


def test_the_url_restores_the_view(root):
    root_dir, ids = root
    rid = ids["unseen"]
    url = (
        f"http://127.0.0.1:8050/?rec={ids['source']}&rec={rid}&focus={rid}&step=12&projection=tsne&colour=type"
        "&agent=3&heads=2&tab=compare&window=4&compare=checkpoint"
    )
    v = _layout_values(A.build_layout(root_dir, url))
    assert v["selected"] == [ids["source"], rid] and v["focus"] == rid and v["step"] == 12
    assert (v["method"], v["colour"], v["agent"], v["head"], v["tabs"], v["trail"], v["compare-colour"]) == (
        "tsne",
        "type",
        3,
        "2",
        "compare",
        4,
        "checkpoint",
    )
    # with a projection service the layout carries the first step's figures: the role plot and
    # the map drawn at once, the plots below them as placeholders with their figures in a store
    # (drawn after the first frame: assets/deferred_figures.js), each the callbacks' own figure
    props = A.initial_props(
        root_dir,
        ProjectionService(),
        A.parse_query(
            url.split("8050")[1], methods=tuple(A.METHODS), colours=tuple(fg.COLOUR_MODES), tabs=A.TAB_VALUES
        ),
    )
    assert props["map-graph"]["figure"]["data"] and "meta" not in props["role-graph"]["figure"]["layout"]
    later = props["deferred-figures"]["data"]
    assert set(later) == {"timeline-graph", "attn-heat", "mixer-heat", "attn-bars", "mixer-bars"}
    for gid in later:
        assert props[gid]["figure"]["layout"]["meta"] == A.DEFERRED_META and not props[gid]["figure"]["data"]
    timeline, heat, mixer = A.episode_views(root_dir, rid, 3, "2", props["version"]["data"])
    assert as_json(later["timeline-graph"]) == as_json(timeline) and as_json(later["attn-heat"]) == as_json(heat)
    # the app reads the page's URL from the layout request's Referer
    app = A.create_app(root_dir)
    body = app.server.test_client().get("/_dash-layout", headers={"Referer": url}).get_json()
    assert '"tsne"' in str(body).replace("'", '"') and rid in str(body)
    # malformed values fall back to the defaults; the recording listing keeps only real ids
    bad = _layout_values(A.build_layout(root_dir, "/?step=-3&projection=nope&window=99&agent=x&tab=<b>&rec=../../etc"))
    assert (bad["method"], bad["step"], bad["trail"], bad["tabs"]) == ("pca", 0, 8, "episode")
    *_, selected = A.refresh_recordings(root_dir, 0, bad["selected"], None)
    assert selected == [sorted(ids.values())[0]]
    *_, kept = A.refresh_recordings(root_dir, 0, v["selected"], None)
    assert kept == v["selected"]  # the URL's recordings exist: kept as they are
    # page.js writes the same parameters back (history.replaceState) and owns the page-wide keys
    js = (A.ASSETS / "page.js").read_text()
    for key in ("rec", "focus", "step", "projection", "colour", "agent", "heads", "tab", "window"):
        assert f'"{key}"' in js
    assert "replaceState" in js and "isTextField" in js


def test_slider_marks_never_touch():
    for last in range(1, 400):
        marks = sorted(A.slider_marks(last))
        assert marks[0] == 0 and marks[-1] == last
        gaps = np.diff(marks)
        assert (gaps >= 5).all() or last < 10, (last, marks)
    assert 60 not in A.slider_marks(61) and 61 in A.slider_marks(61)


def as_json(figure) -> str:
    import plotly.utils

    return json.dumps(figure, cls=plotly.utils.PlotlyJSONEncoder, sort_keys=True)


def test_clicks_select_the_agent_everywhere(root, service):
    root_dir, ids = root
    focus = ids["source"]
    store = _pca_store(service, root_dir, [focus])
    role, map_fig = _step(service, root_dir, store, focus, 30, agent=0)[:2]
    # a click on agent 4 in the role plot: customdata [step, agent]
    pt = next(d for d in role["data"] if d.get("mode") == "markers+text")
    k = list(np.asarray(pt["customdata"])[:, 1]).index(int(np.asarray(pt["customdata"])[0, 1]))
    a_role = int(np.asarray(pt["customdata"])[k, 1])
    click = {"points": [{"customdata": [30, a_role]}]}
    assert A.select_agent(root_dir, focus, click, None, None, None, 9, "role-graph") == (a_role, no_update)
    # a click on a unit on the map: allies select, enemies do not
    agents = _trace("agents", map_fig)[0]
    u = int(agents["customdata"][-1])
    assert A.select_agent(root_dir, focus, None, {"points": [{"customdata": u}]}, None, None, 0, "map-graph")[0] == u
    enemy = int(_trace("enemies", map_fig)[0]["customdata"][0])
    assert A.select_agent(root_dir, focus, None, {"points": [{"customdata": enemy}]}, None, None, 0, "map-graph") == (
        no_update,
        no_update,
    )
    # a timeline cell selects its agent and moves to its step
    assert A.select_agent(
        root_dir, focus, None, None, {"points": [{"customdata": 7, "x": 88}]}, None, 0, "timeline-graph"
    ) == (7, 88)
    # an entity row of the attention heatmap that is an ally selects that ally
    view = D.load_view(root_dir / focus)
    row = view.entity_names[0][2]  # agent 0's third entity: ally 3
    assert A.select_agent(root_dir, focus, None, None, None, {"points": [{"y": row}]}, 0, "attn-heat")[0] == 3
    # the inspected agent's row is marked in the timeline
    tl = A.episode_views(root_dir, focus, 7, "mean", None)[0]
    rows = tl["layout"]["yaxis"]["ticktext"]
    assert rows[7].startswith("▶ ") and sum(y.startswith("▶") for y in rows) == 1
    assert list(tl["layout"]["yaxis"]["tickvals"]) == list(tl["data"][0]["y"]) == list(range(view.N))
    # an agent change alone leaves the timeline (the page relabels its rows) and sends the heatmaps
    unchanged, heat, mixer = A.episode_views(root_dir, focus, 2, "mean", None, trigger="agent")
    assert unchanged is no_update and fg.timeline_row_names(view, 2)[2].startswith("▶ ")
    whole = A.episode_views(root_dir, focus, 2, "mean", None)
    assert as_json(heat) == as_json(whole[1]) and as_json(mixer) == as_json(whole[2])
    # a heads change redraws the entity heatmap only; a selection change the timeline only
    _, heat_all, same = A.episode_views(root_dir, focus, 2, "all", None, trigger="head")
    assert same is A.no_update and as_json(heat_all) == as_json(A.episode_views(root_dir, focus, 2, "all", None)[1])
    assert A.episode_views(root_dir, focus, 2, "mean", None, trigger="selection")[1:] == (A.no_update, A.no_update)


def test_box_selection_is_outlined_listed_and_exported_as_csv(root, service):
    import csv
    import io

    from viz_app.dashboard import selection as S

    root_dir, ids = root
    focus = ids["source"]
    store = _pca_store(service, root_dir, [focus])
    coords = service.get(store["shown"]).for_id(focus)
    picked = [[40, 2], [41, 2], [42, 2], [50, 5]]
    sel = A.update_selection(
        service, root_dir, store, focus, {"points": [{"customdata": c} for c in picked]}, None, "role-graph"
    )
    assert sel["points"] == [[focus, t, i] for t, i in picked]
    tl = A.episode_views(root_dir, focus, 0, "mean", None, sel)[0]
    outline = _trace("selected", tl)[0]
    view = D.load_view(root_dir / focus)
    assert outline["x"] == [40, 41, 42, 50] and outline["y"][0] == 2  # the row of agent 2
    listing = str(A.selection_summary(root_dir, sel))
    assert "4 agent-steps selected" in listing and "ally 2 (marine): steps 40–42" in listing
    got = A.export_csv(service, root_dir, 1, sel, store, focus)
    rows = list(csv.DictReader(io.StringIO(got["content"])))
    assert list(rows[0]) == S.CSV_COLUMNS and len(rows) == 4 and got["filename"].endswith(".csv")
    raw = D.load_trace(root_dir / focus).arrays
    for r, (t, i) in zip(rows, picked):
        assert (int(r["step"]), int(r["agent"]), r["unit"]) == (t, i, view.agent_label(i))
        assert float(r["x"]) == pytest.approx(float(coords[t, i, 0]), rel=1e-5)
        assert float(r["y"]) == pytest.approx(float(coords[t, i, 1]), rel=1e-5)
        assert int(r["cluster"]) == int(raw["cluster_step"][t, i]) and int(r["action"]) == int(raw["action"][t, i])
        # the Roles tab's name of the cluster (whole episode, recorded clusters)
        roles = profiles_of(root_dir / focus, "recorded", "all")
        assert r["role_name"] == (roles.clusters[int(r["cluster"])].name if int(r["cluster"]) >= 0 else "dead")
    # the cross-task plot's customdata names the recording by its index in the projection
    both = [ids["source"], ids["unseen"]]
    store2, _, _ = A.projection_status(service, root_dir, _version(root_dir, both), "pca", 0, None)
    sel2 = A.update_selection(
        service,
        root_dir,
        store2,
        focus,
        None,
        {"points": [{"customdata": [1, 3, 4]}, {"customdata": [0, 9, 1]}]},
        "compare-graph",
    )
    assert sel2["points"] == [[ids["unseen"], 3, 4], [ids["source"], 9, 1]]
    assert "in 2 recordings" in str(A.selection_summary(root_dir, sel2))
    # nothing selected: every agent-step of the focus recording
    full = A.export_csv(service, root_dir, 1, {"points": []}, store, focus)
    assert full["content"].count("\n") == 1 + view.T * view.N


def test_switching_method_keeps_the_previous_projection_drawn(tmp_path, service):
    D.clear_cache()
    rid = write_recording(tmp_path, n_steps=60, seed=3).relative_to(tmp_path).as_posix()
    version = _version(tmp_path, [rid])
    pca = _pca_store(service, tmp_path, [rid])
    store, progress, disabled = A.projection_status(service, tmp_path, version, "tsne", 0, pca)
    if store["state"] != "ready":
        assert store["state"] == "stale" and store["shown"] == pca["key"] and not disabled
        assert "showing the PCA fit meanwhile" in str(progress)
        role = _step(service, tmp_path, store, rid, 5)[0]
        assert "PCA" in role["layout"]["title"]["text"] and "t-SNE fitting" in str(role["layout"]["annotations"])
        assert A.figure3_view(service, tmp_path, store, rid, "cluster")["data"]  # Figure 3 stays drawn too
    st = service.wait(tmp_path, [rid], "tsne", timeout=120)
    assert st.state == "ready" and st.projection.method == "tsne"


def test_tsne_reports_iterations_and_time_left(tmp_path):
    from viz_app.dashboard import projections as P

    seen = []
    x = np.random.default_rng(0).normal(size=(120, 6))
    y, fitted = P.fit_2d_info(x, "tsne", lambda d, t: seen.append((d, t)))
    assert y.shape == (120, 2) and fitted == 120
    total = P.PARAMS["tsne"]["max_iter"]
    assert seen[-1] == (total, total) and [d for d, _ in seen] == sorted(d for d, _ in seen) and len(seen) > 10
    np.testing.assert_array_equal(y, P.fit_2d(x, "tsne"))  # counting does not change the fit
    # the page's progress line: iterations and an estimate of the time left
    st = P.Status(
        state="running",
        method="tsne",
        phase="iteration 400 / 1,000",
        fraction=0.46,
        elapsed=4.0,
        iterations=(400, 1000),
        eta=6.0,
    )
    text = str(A._progress_children(st))
    assert "iteration 400 / 1,000" in text and "about 6 s left" in text


def test_long_selections_are_subsampled_and_the_rest_placed(tmp_path):
    from viz_app.dashboard import projections as P

    rng = np.random.default_rng(1)
    centres = np.array([[0.0] * 4, [8.0] * 4])
    lab = rng.integers(0, 2, 400)
    x = centres[lab] + rng.normal(0, 0.3, (400, 4))
    y, fitted = P.fit_2d_info(x, "tsne", max_fit=150)
    assert fitted == 150 and np.isfinite(y).all()
    # points placed afterwards land with their own cluster: nearer its centre than the other's
    c = np.stack([y[lab == k].mean(axis=0) for k in (0, 1)])
    near = np.argmin(((y[:, None] - c[None]) ** 2).sum(-1), axis=1)
    assert (near == lab).mean() > 0.98


def test_replay_time_projections_are_found_from_any_root(tmp_path):
    from viz_app.dashboard import projections as P

    D.clear_cache()
    path = write_recording(tmp_path / "recordings", n_steps=30, seed=2)
    written = P.precompute([path], ["pca"], log=lambda *_: None)
    assert len(written) == 1 and written[0].is_file()
    for root_dir in (tmp_path / "recordings", tmp_path, path.parent):  # the dashboard opened anywhere above
        st = ProjectionService().request(root_dir, [path.relative_to(root_dir).as_posix()], "pca")
        assert st.state == "ready" and st.projection.source == "disk cache", root_dir
        assert st.projection.explained and 0 < st.projection.explained[1] <= st.projection.explained[0] < 1


def test_pca_axes_say_how_much_variance_they_explain(root, service):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    p = service.get(store["shown"])
    view = D.load_view(root_dir / ids["source"])
    x = view.points.reshape(-1, view.points.shape[-1]).astype(np.float64)
    var = np.var(fit_2d(x, "pca").astype(np.float64), axis=0) / np.var(x, axis=0).sum()
    np.testing.assert_allclose(p.explained, var, rtol=1e-3)
    role = _step(service, root_dir, store, ids["source"], 3)[0]
    assert role["layout"]["xaxis"]["title"]["text"] == f"PC1 · {100 * p.explained[0]:.0f}% of variance"


def test_inspector_opens_on_the_first_living_agent_and_marks_death(tmp_path, service):
    D.clear_cache()
    path = write_recording(tmp_path, n_steps=80, seed=5)
    rid = path.relative_to(tmp_path).as_posix()
    view = D.load_view(path)
    dead_at = {i: view.death_step(i) for i in range(view.N)}
    i_dead = next(i for i, d in dead_at.items() if d is not None)
    t = dead_at[i_dead] + 1
    version = _version(tmp_path, [rid])
    meta = A.focus_meta(tmp_path, rid, version, t, [], None, None)
    assert view.agent_alive[t, meta[4]] and all(not view.agent_alive[t, j] for j in range(meta[4]))
    assert f"† step {dead_at[i_dead]}" in meta[3][i_dead]["label"]
    store = _pca_store(service, tmp_path, [rid])
    bars = _step(service, tmp_path, store, rid, t, agent=i_dead)[2]
    assert f"dead at step {t} (died at step {dead_at[i_dead]})" in str(bars["layout"]["annotations"])
    heat = A.episode_views(tmp_path, rid, i_dead, "mean", None)[1]
    shade = heat["layout"]["shapes"][0]
    assert shade["x0"] == dead_at[i_dead] - 0.5 and f"dies at step {dead_at[i_dead]}" in str(
        heat["layout"]["annotations"]
    )


def test_cross_task_view_warns_when_checkpoints_differ(tmp_path, service):
    D.clear_cache()
    a = write_recording(tmp_path, checkpoint="mcrr-a", n_steps=30, seed=0).relative_to(tmp_path).as_posix()
    b = write_recording(tmp_path, checkpoint="mcrr-b", n_steps=30, seed=1).relative_to(tmp_path).as_posix()
    one, _, _ = A.projection_status(service, tmp_path, _version(tmp_path, [a]), "pca", 0, None)
    fig1 = A.compare_view(service, tmp_path, one, "task", [])
    assert "1 recording" in fig1["layout"]["title"]["text"] and "1 recordings" not in fig1["layout"]["title"]["text"]
    assert "different checkpoints" not in str(fig1["layout"].get("annotations"))
    two, _, _ = A.projection_status(service, tmp_path, _version(tmp_path, [a, b]), "pca", 0, None)
    fig2 = A.compare_view(service, tmp_path, two, "task", [])
    assert "different checkpoints (mcrr-a, mcrr-b)" in str(fig2["layout"]["annotations"])


def test_map_is_zoomed_to_the_living_units_and_has_a_legend(root, service):
    root_dir, ids = root
    view = D.load_view(root_dir / ids["source"])
    xy = view.pos[view.alive]
    x0, x1, y0, y1 = view.map_extent
    assert x0 < xy[:, 0].min() and x1 > xy[:, 0].max() and y0 < xy[:, 1].min() and y1 > xy[:, 1].max()
    span = max(xy[:, 0].max() - xy[:, 0].min(), xy[:, 1].max() - xy[:, 1].min())
    assert max(x1 - x0, y1 - y0) < 1.3 * span + 4  # padded a little, not the whole map
    legend = str(A.map_legend(root_dir, ids["source"]))
    for item in (
        "● marine",
        "■ marauder",
        "◆ medivac",
        "enemy (grey, red edge)",
        view.role_label(0),
        "ally attacks",
        "heals",
    ):
        assert item.split(" ", 1)[-1] in legend
    assert [g for g, _, name in fg.map_legend_items(view) if name == "marauder"] == ["■"]


def test_empty_folder_hint_names_this_folder(tmp_path):
    *_, summary, _, _ = A.refresh_recordings(tmp_path, 0, [], None)
    assert f"--out {tmp_path}" in summary


def test_replay_projections_sink_writes_the_cache_after_each_episode(tmp_path):
    import argparse

    from viz_app.plugin import projections_sink_factory

    with pytest.raises(SystemExit, match="unknown method tsnee"):
        projections_sink_factory(argparse.Namespace(out=str(tmp_path), projections="pca,tsnee"))
    path = write_recording(tmp_path, n_steps=20, seed=1, episode=0)
    sink, close = projections_sink_factory(argparse.Namespace(out=str(path.parent), projections="pca"))
    sink(D.load_trace(path))
    close()
    assert len(list(path.parent.glob("episode_000.trace.safetensors.proj-pca-*.npz"))) == 1
    st = ProjectionService().request(tmp_path, [path.relative_to(tmp_path).as_posix()], "pca")
    assert st.state == "ready" and st.projection.source == "disk cache"


def _bars_at(tables: dict, s: int) -> dict:
    """A step of step_data's bar tables, put together as assets/step_view.js (barsFigure) does."""
    from viz_app.dashboard.figures import merged

    if str(s) in tables["dead"]:
        return tables["dead"][str(s)]
    data = [
        merged(tr, {"x": tables["x"][s][k], "marker": {"opacity": tables["opacity"][s]}})
        for k, tr in enumerate(tables["template"]["data"])
    ]
    layout = merged(tables["template"]["layout"], {"title": {"text": tables["title"][s]}})
    if tables["xmax"]:
        layout = merged(layout, {"xaxis": {"range": [0, tables["xmax"][s]]}})
    return {"data": data, "layout": layout}


@pytest.mark.parametrize("head", ["mean", "1", "all"])
def test_the_bar_tables_give_the_servers_bar_figure_of_every_step(tmp_path, head):
    """The page draws a step's attention and mixer bars from per-step tables; at every step, the
    living and the dead, they are the server's figures of that step (weights to 4 decimals)."""
    import json

    from viz_app.dashboard import figures as fg
    from viz_app.dashboard import step_data as sd

    D.clear_cache()
    view = D.load_view(write_recording(tmp_path, n_steps=40, seed=2))
    agent = next(i for i in range(view.N) if view.death_step(i) is not None)  # one that dies
    tables = json.loads(json.dumps(sd.agent_data(view, agent, head, True)))
    assert 0 < len(tables["bars"]["dead"]) < view.T
    for s in range(view.T):
        for got, want in (
            (tables["bars"], fg.attention_bars(view, agent, head, s)),
            (tables["mbars"], fg.mixer_bars(view, agent, s)),
        ):
            g, w = _bars_at(got, s), json.loads(json.dumps(sd.plain(want)))
            if head == "all" and str(s) not in got["dead"]:  # the x range: rounded to 4 decimals
                assert g["layout"]["xaxis"]["range"] == pytest.approx(w["layout"]["xaxis"]["range"], abs=1e-3)
                g["layout"]["xaxis"]["range"] = w["layout"]["xaxis"]["range"]
            assert g["layout"] == w["layout"], s
            assert len(g["data"]) == len(w["data"])
            for gt, wt in zip(g["data"], w["data"]):
                np.testing.assert_allclose(gt["x"], wt["x"], atol=1e-4)
                assert gt["y"] == wt["y"] and gt["name"] == wt["name"]
                np.testing.assert_allclose(gt["marker"]["opacity"], wt["marker"]["opacity"])
