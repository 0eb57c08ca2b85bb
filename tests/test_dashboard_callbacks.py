"""The dashboard's callbacks, called directly on synthetic traces (no browser).

Each view the researcher relies on is checked against the trace it was drawn from: the joint
projection and its cache file, the step views, Figure 3, the cluster timeline, attention
(mean over heads), the map, cross-task projection, live growth, damaged files and path safety.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np
import pytest
from dash import no_update

from viz_app.synthetic_traces import make_trace, write_recording, write_sample_root
from mcrr_core.replay.trace import save_trace
from viz_app.dashboard import app as A
from viz_app.dashboard import data as D
from viz_app.dashboard import figures as fg
from viz_app.dashboard.projections import ProjectionService, cache_path, fit_2d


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
    assert (r.checkpoint, r.task, r.task_kind, r.series, r.episode, r.won, r.length, r.status) == \
        ("mcrr-mmm", "MMM1", "unseen", "MMM", 0, False, 150, "complete")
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
    assert A.mark_rows([ids["unseen"]], [{"type": A.ROW, "rid": ids["source"]}, {"type": A.ROW, "rid": ids["unseen"]}]) \
        == ["rec-btn", "rec-btn selected"]


def test_pca_projection_is_one_fit_over_all_steps_and_reuses_its_cache_file(root, service):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    proj = service.get(store["shown"])
    view = D.load_view(root_dir / ids["source"])
    coords = proj.for_id(ids["source"])
    assert coords.shape == (150, 10, 2)
    np.testing.assert_allclose(coords.reshape(-1, 2), fit_2d(view.points.reshape(-1, view.points.shape[-1]), "pca"),
                               atol=1e-4)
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
    to_go = float(sum(0.99 ** k * r for k, r in enumerate(view.reward[60:].astype(np.float64))))
    assert f"Q_tot {view.q_tot[60]:.2f} (discounted return to go {to_go:.2f})" in info[0]
    current = [d for d in role["data"] if d.get("mode") == "markers+text"]
    assert sum(len(d["x"]) for d in current) == view.N
    xs = np.concatenate([d["x"] for d in current])
    assert set(np.round(xs, 5)) == set(np.round(coords[60, :, 0], 5))
    trail = [d for d in role["data"] if d.get("name") == "trail" and d["mode"] == "markers"][0]
    assert len(trail["x"]) == 5 * view.N
    assert "step 60" in role["layout"]["title"]["text"]
    assert role["layout"]["xaxis"]["range"] == [service.get(store["shown"]).extent[0], service.get(store["shown"]).extent[1]]
    # the time plots do not depend on the step: their step line is placed in the browser
    assert all("shapes" not in fig["layout"] for fig in A.episode_views(root_dir, focus, 0, "mean", None))
    js = (A.ASSETS / "step_marker.js").read_text()
    assert "markStep" in js and all(g in js for g in ("timeline-graph", "attn-heat", "mixer-heat"))
    # hovering a point names agent, unit type, step and cluster
    hover = current[0]["hovertext"][0]
    assert "agent" in hover and "step 60" in hover and "role cluster" in hover
    assert any(t in hover for t in ("marine", "marauder", "medivac"))
    # the step is clamped to the episode
    assert _step(service, root_dir, store, focus, 10_000)[4] == "step 149 / 149"


@pytest.mark.parametrize("mode,expected", [
    ("cluster", {"role 0", "role 1", "role 2", "dead"}),
    ("type", {"marauder", "marine", "medivac"}),
    ("agent", {f"agent {i}" for i in range(10)}),
    ("alive", {"alive", "dead"}),
])
def test_colour_modes(root, service, mode, expected):
    root_dir, ids = root
    store = _pca_store(service, root_dir, [ids["source"]])
    role = _step(service, root_dir, store, ids["source"], 149, colour=mode, trail=0)[0]
    names = {d["name"] for d in role["data"] if d.get("mode") == "markers+text"}
    view = D.load_view(root_dir / ids["source"])
    want = set(fg.categories(view, np.full(view.N, 149), np.arange(view.N), mode)[0])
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
    numbered = [d for d in fig["data"] if d.get("mode") == "markers+text"]
    assert sum(len(d["x"]) for d in numbered) == 3 * 10
    assert any(s["type"] == "circle" for s in lay["shapes"])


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
    assert "agent 3 (marine)" in heat["layout"]["title"]["text"]
    store = _pca_store(service, root_dir, [ids["source"]])
    bars = _step(service, root_dir, store, ids["source"], 77, agent=agent)[2]
    np.testing.assert_allclose(bars["data"][0]["x"], raw[77, agent].mean(axis=0), rtol=1e-6)
    # one head, and all heads side by side
    one = _step(service, root_dir, store, ids["source"], 77, agent=agent, head="2")[2]
    np.testing.assert_allclose(one["data"][0]["x"], raw[77, agent, 2])
    allh = _step(service, root_dir, store, ids["source"], 77, agent=agent, head="all")[2]
    assert len(allh["data"]) == raw.shape[2]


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
    m = _step(service, root_dir, store, focus, t, agent=int(np.nonzero(alive[:view.N])[0][0]))[1]
    agents, enemies = _trace("agents", m)[0], _trace("enemies", m)
    assert len(agents["x"]) == int(alive[:view.N].sum())
    assert sum(len(e["x"]) for e in enemies) == int(alive[view.N:].sum())
    np.testing.assert_allclose(sorted(agents["x"]), sorted(view.pos[t, :view.N][alive[:view.N], 0]))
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
    assert set(_row_ids(bad_rows)) == {"broken-s0/episode_000.trace.safetensors", "foreign/episode_000.trace.safetensors"}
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


@pytest.mark.parametrize("rid", ["../outside/episode_000.trace.safetensors", "/etc/passwd",
                                 "mcrr-mmm-MMM-s0/../../x.trace.safetensors", "..", "", None, 3,
                                 "mcrr-mmm-MMM-s0/episode_000.trace.safetensors.proj-pca-0.npz"])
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
    assert A.toggle_play(0, True) == (True, "▶ Play", "play-btn")
    assert A.toggle_play(1, True)[0] is False       # playing: the tick runs
    assert A.toggle_play(2, False)[0] is True       # paused again
    assert A.advance_step(1, 10, 149) == 11 and A.advance_step(1, 149, 149) == 0
    app = A.create_app(root_dir)
    assert app.title == "mcrr · role studio" and len(app.callback_map) >= 10


def test_benchmark_runs_and_meets_its_targets(capsys):
    from viz_app import dashboard_bench
    assert dashboard_bench.main(["--steps", "30", "--repeats", "5", "--no-tsne", "--no-umap"]) == 0
    out = capsys.readouterr().out
    import json
    recs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert {r["metric"] for r in recs} == {"first_render_pca_ms", "step_change_ms"}
    assert all(r["ok"] for r in recs), recs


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
    assert A.focus_meta(tmp_path, rid, version, 0, ["follow"], None, None)[0] == 0


def test_a_queued_fit_nobody_waits_for_is_skipped(tmp_path):
    from viz_app.dashboard import projections as P
    svc = ProjectionService()
    job = P._Job(key="k", family=("tsne", ("x",)))
    job.wanted -= 10 * P.ABANDONED_S
    svc._jobs["k"] = job
    svc._run(job, tmp_path, ("x",), [], "tsne")
    assert "k" not in svc._jobs and svc.get("k") is None
