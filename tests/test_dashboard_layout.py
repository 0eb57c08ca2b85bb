"""Layout properties of the dashboard's figures, stated on the Plotly figure dicts (and, for the
legend's drawn box, in headless Chromium): small multiples that do not overlap, Figure 3's
circles and numbers inside its panels and its legend over no axis title, one role name per
cluster in every view, the CSV's role-profile columns, readable transition labels, cross-task
legend entries that tell episodes apart, numbered enemies on the map."""

import csv
import io
from pathlib import Path

import numpy as np
import pytest

from mcrr_core.replay.trace import load_trace
from mcrr_core.roles.features import ACTION_KINDS, step_features
from viz_app.dashboard import app as A
from viz_app.dashboard import data as D
from viz_app.dashboard import figure3_labels as F3
from viz_app.dashboard import figures as fg
from viz_app.dashboard import selection as S
from viz_app.dashboard.projections import ProjectionService, pca_2d
from viz_app.dashboard.roles_tab import profiles_of, transition_figure, wrap_label
from viz_app.synthetic_traces import write_recording


@pytest.fixture()
def rec(tmp_path):
    D.clear_cache()
    path = write_recording(tmp_path, task="MMM", seed=0, n_steps=60)
    return tmp_path, path.relative_to(tmp_path).as_posix(), D.load_view(path)


def _coords(view):
    return pca_2d(view.points.reshape(-1, view.points.shape[-1]).astype(np.float64))[0].reshape(view.T, view.N, 2)


# ------------------------------------------------------------------ 1. all heads
def test_all_heads_heatmap_is_small_multiples_with_disjoint_domains(rec):
    _, _, view = rec
    fig = fg.attention_heatmap(view, 0, "all")
    lay = fig["layout"]
    H = view.n_heads
    xaxes = sorted((k for k in lay if k.startswith("xaxis")), key=lambda k: int(k[5:] or 1))
    assert len(xaxes) == H and all("domain" in lay[k] for k in xaxes)
    doms = [lay[k]["domain"] for k in xaxes]
    for a, b in zip(doms, doms[1:]):
        assert a[0] < a[1] < b[0] < b[1]  # left to right, with a gap
    assert doms[0][0] >= 0 and doms[-1][1] <= 1
    # one heatmap per head on its own axes, each named in its own axis title
    heat = [d for d in fig["data"] if d["type"] == "heatmap"]
    assert [d["xaxis"] for d in heat] == ["x"] + [f"x{h + 1}" for h in range(1, H)]
    assert [lay[k]["title"]["text"] for k in xaxes] == [f"head {h} · step" for h in range(H)]
    np.testing.assert_allclose(np.asarray(heat[2]["z"]), view.ent_att[:, 0, 2].T)


# ------------------------------------------------------------------ 2. Figure 3
def test_figure3_circles_and_numbers_lie_inside_the_panels(rec):
    _, _, view = rec
    coords = _coords(view)
    ext = (coords[..., 0].min(), coords[..., 0].max(), coords[..., 1].min(), coords[..., 1].max())
    fig = fg.figure3(view, coords, extent=ext, method="PCA")
    lay = fig["layout"]
    circles = [s for s in lay["shapes"] if s["type"] == "circle"]
    assert circles
    for s in circles:
        ax = s["xref"][1:]
        xr, yr = lay[f"xaxis{ax}"]["range"], lay[f"yaxis{ax}"]["range"]
        assert xr[0] <= s["x0"] < s["x1"] <= xr[1] and yr[0] <= s["y0"] < s["y1"] <= yr[1]
    # every point drawn lies inside its panel's ranges, away from the edge by the label padding
    xr, yr = lay["xaxis"]["range"], lay["yaxis"]["range"]
    pts = [(x, y) for d in fig["data"] for x, y in zip(d["x"], d["y"])]
    assert all(xr[0] < x < xr[1] and yr[0] < y < yr[1] for x, y in pts)
    # the number labels: placed boxes inside the panel (panel fractions)
    for d in fig["data"]:
        if d.get("name") != "agent numbers":
            continue
        for x, y, text, pos in zip(d["x"], d["y"], d["text"], d["textposition"]):
            u, v = (x - xr[0]) / (xr[1] - xr[0]), (y - yr[0]) / (yr[1] - yr[0])
            b = F3.label_box(u, v, text, pos, fg.FIG3_FONT, fg.FIG3_MARKER)
            assert -0.02 <= b[0] and b[1] <= 1.02 and -0.02 <= b[2] and b[3] <= 1.02, (text, pos, b)


def test_label_placement_merges_a_spot_and_keeps_labels_apart():
    # seven agents on one spot at the left edge and two close ones in the middle
    uv = np.array([[0.02, 0.5]] * 7 + [[0.5, 0.5], [0.5, 0.53], [0.98, 0.98]])
    labels = F3.place_labels(uv, [str(k) for k in range(10)], font=11, marker=7)
    texts = [t for _, t, _, _ in labels]
    assert texts[0] == "0,1,2,3,4,5,6" and "7,8" in texts  # one label per spot, not seven
    first = labels[0]
    assert first[2].endswith("right")  # at the left edge the label goes to the right, inside
    corner = labels[-1]
    assert corner[1] == "9" and corner[2].startswith("bottom")  # at the top-right corner: below it
    assert all(0 <= b[0] and b[1] <= 1 and 0 <= b[2] and b[3] <= 1 for _, _, _, b in labels)  # inside
    boxes = [b for _, _, _, b in labels]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert F3._overlap(boxes[i], boxes[j]) == 0


def test_panel_ranges_hold_circles_and_pad():
    xr, yr = F3.panel_ranges((0, 10, 0, 4), [(9.5, 2, 2.0)], pad=0.1)
    assert xr[1] >= 11.5 and yr[0] <= 0 and yr[1] >= 4
    assert xr == pytest.approx([-1.15, 12.65]) and yr == pytest.approx([-0.4, 4.4])


browser = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")


@pytest.mark.skipif(not Path("/usr/bin/chromium").exists(), reason="Debian's chromium is not installed")
def test_figure3_legend_covers_no_axis_title_on_screen_and_in_the_publication_export(rec):
    from viz_app.figure_boxes import FigurePage, intersects

    _, _, view = rec
    fig = fg.figure3(view, _coords(view), method="PCA")
    with FigurePage() as fp:
        for w, h, light in ((1240, 430, False), (1880, 430, False), (700, 260, True)):
            b = fp.draw(fig, w, h, light=light)
            assert b["legend"] and len(b["xtitle"]) == 3, (w, h)
            for lg in b["legend"]:
                assert lg[3] <= h + 0.5 and lg[1] >= 0  # inside the figure
                for t in b["xtitle"] + b["ytitle"]:
                    assert not intersects(lg, t), (w, h, lg, t)
            # every agent number is drawn inside the figure (none cut at a panel's top or bottom)
            assert all(0 <= t[1] and t[3] <= h for t in b["points_text"])


# ------------------------------------------------------------------ 3. role names
def test_role_names_are_the_roles_tabs_in_every_view(rec):
    root, rid, view = rec
    roles = profiles_of(root / rid, "recorded", "all")  # the Roles tab's code path
    assert view.role_names == [p.name for p in roles.clusters]
    assert len(set(view.role_names)) == len(view.role_names)
    label = [f"{c} {n}" for c, n in enumerate(view.role_names)]
    _, _, order = fg.categories(view, np.zeros(view.N, int), np.arange(view.N), "cluster")
    assert order == label + ["dead"]
    t, i = next((t, i) for t in range(view.T) for i in range(view.N) if view.cluster[t, i] >= 0)
    c = int(view.cluster[t, i])
    assert f"role {c} · {view.role_names[c]}" in view.hover[t, i]
    tl = fg.timeline_figure(view)
    assert tl["data"][0]["colorbar"]["ticktext"][1:] == [fg._short(x, 24) for x in label]
    assert f"role {c} · {view.role_names[c]}" in tl["data"][0]["hovertext"][i][t]
    assert [n for _, _, n in fg.map_legend_items(view) if n[0].isdigit()] == label


# ------------------------------------------------------------------ 4. CSV
def test_csv_parses_with_the_role_profile_columns(rec):
    root, rid, view = rec
    text, name = S.selection_csv(ProjectionService(), root, None, None, rid)  # every agent-step
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0]) == S.CSV_COLUMNS and len(rows) == view.T * view.N
    for col in ("dist_nearest_enemy", "dist_team_centroid", "front_line", "focus_fire", "retreat", "action_kind"):
        assert col in S.CSV_COLUMNS
    tr = load_trace(root / rid)
    f = step_features(tr.header, tr.arrays)
    a = tr.arrays
    N = view.N
    for r in rows[:: max(1, len(rows) // 40)]:
        t, i = int(r["step"]), int(r["agent"])
        assert r["action_kind"] == ACTION_KINDS[int(f.kind[t, i])]
        # nearest living enemy, by hand from the positions
        en = [u for u in range(N, a["unit_pos"].shape[1]) if a["unit_alive"][t, u]]
        if en:
            d = min(float(np.hypot(*(a["unit_pos"][t, u] - a["unit_pos"][t, i]))) for u in en)
            assert float(r["dist_nearest_enemy"]) == pytest.approx(d, rel=1e-3)
        assert r["front_line"] in ("0", "1", "")
        is_attack = r["action_kind"] == "attack" and int(f.target[t, i]) >= 0
        assert (r["focus_fire"] in ("0", "1")) if is_attack else r["focus_fire"] == ""
        # retreat: defined for a move while an enemy lives, else empty
        assert r["retreat"] in (("0", "1") if r["action_kind"].startswith("move") and en else ("",))
        c = int(r["cluster"])
        assert r["role_name"] == (view.role_names[c] if c >= 0 else "dead")


# ------------------------------------------------------------------ 5. transition labels
def test_transition_labels_are_wrapped_and_the_hover_names_both_roles(rec):
    root, rid, view = rec
    rr = profiles_of(root / rid, "recorded", "all")
    fig = transition_figure(rr)
    xt = fig["layout"]["xaxis"]["ticktext"]
    width = max(8, 60 // rr.k)
    for text, p in zip(xt, rr.clusters):
        lines = text.split("<br>")
        assert " ".join(lines) == f"{p.cluster} {p.name}"  # nothing dropped
        assert all(len(ln) <= width or " " not in ln for ln in lines)
    hover = fig["data"][0]["hovertext"][0][1]
    assert f"0 {rr.clusters[0].name}" in hover and f"1 {rr.clusters[1].name}" in hover
    assert wrap_label("back-line mixed move/attack", 12) == "back-line<br>mixed<br>move/attack"


# ------------------------------------------------------------------ 6. cross-task view
def test_cross_task_legend_tells_episodes_apart_and_the_tab_lists_the_selection(tmp_path):
    D.clear_cache()
    paths = [write_recording(tmp_path, task="MMM1", task_kind="unseen", seed=0, episode=e, n_steps=30) for e in (0, 1)]
    views = [D.load_view(p) for p in paths]
    coords = [_coords(v) for v in views]
    for mode in ("task", "recording", "cluster"):
        fig = fg.compare_figure(views, coords, mode=mode)
        names = [d["name"] for d in fig["data"]]
        assert len(set(names)) == len(names), mode
        assert any("ep0" in n for n in names) and any("ep1" in n for n in names)
    app = A.create_app(tmp_path)
    outs = [k for k in app.callback_map if "compare-selection-list.children" in k]
    assert outs and "selection-list.children" in outs[0]  # one callback fills both lists
    listing = str(A.selection_summary(tmp_path, {"points": [[str(p.relative_to(tmp_path)), 3, 1] for p in paths]}))
    assert "MMM1 s0 ep0 · " in listing and "MMM1 s0 ep1 · " in listing  # the list tells them apart too
    tl = fg.timeline_figure(views[0], selected=[(3, 1), (4, 1)])
    assert "2 selected agent-steps of this recording outlined" in tl["layout"]["title"]["text"]


# ------------------------------------------------------------------ 7. the map
def test_map_numbers_enemies_as_the_inspector_names_them(rec):
    _, _, view = rec
    fig = fg.map_figure(view, 0)
    enemies = next(d for d in fig["data"] if d["name"] == "enemies")
    numbers = next(d for d in fig["data"] if d["name"] == "enemy numbers")
    assert fig["data"].index(numbers) > fig["data"].index(enemies)  # drawn over the markers
    assert numbers["textfont"]["size"] < 11 and "middle center" not in numbers["textposition"]  # beside, not on
    # every living enemy numbered once, as the inspector names it; a shared label sits on its group
    listed = [int(n) for text in numbers["text"] for n in text.split(",")]
    assert sorted(listed) == [int(u) - view.N for u in enemies["customdata"]]
    for u in enemies["customdata"]:
        assert view.unit_labels[int(u)].startswith(f"enemy {int(u) - view.N} (")
    for x, y, text in zip(numbers["x"], numbers["y"], numbers["text"]):
        members = [int(n) + view.N for n in text.split(",")]
        assert (x, y) == pytest.approx(tuple(view.pos[0, members].mean(axis=0)))


def test_the_browser_draws_the_same_enemy_numbers_as_the_server(rec):
    """The per-step tables the page draws steps from (step_data.map_tables) carry each step's
    enemy-number labels: the server figure's "enemy numbers" trace of that step, for living and
    dead-shown units alike."""
    from viz_app.dashboard import step_data

    _, _, view = rec
    for show_dead in (False, True):
        tables = step_data.map_tables(view, show_dead, layout={})
        assert len(tables["enemy_numbers"]) == view.T
        for t in range(view.T):
            fig = fg.map_figure(view, t, show_dead=show_dead)
            numbers = next((d for d in fig["data"] if d["name"] == "enemy numbers"), None)
            got = tables["enemy_numbers"][t]
            if numbers is None:
                assert got is None
                continue
            assert got["text"] == numbers["text"] and got["textposition"] == numbers["textposition"]
            assert got["x"] == pytest.approx(numbers["x"]) and got["y"] == pytest.approx(numbers["y"])
    assert "enemy_numbers" in (A.ASSETS / "step_view.js").read_text()
