"""The role-analysis dashboard: layout and callbacks.

    from viz_app.dashboard.app import create_app, run_dashboard
    run_dashboard("recordings")                     # http://127.0.0.1:8050

Every callback is a plain module-level function (first argument: the recordings root, or the
projection service) registered on the app by `register_callbacks`, so tests call them directly.
Ids of recordings that come back from the page are resolved by `data.resolve_id`, which refuses
anything outside the recordings root.

The flow: a 2 s poll lists the traces (headers only) -> the selection's version (ids + mtimes)
-> focus recording and step range, and the projection request (background fit with progress)
-> the step-dependent views (role scatter, map, attention at the step), which only index arrays
precomputed once per (path, mtime); the step markers of the time plots move in the browser
(assets/step_marker.js).
"""
from __future__ import annotations

from pathlib import Path

import dash
import numpy as np
from dash import ALL, ClientsideFunction, Input, Output, State, dcc, html, no_update

from mcrr_core.replay.trace import TraceError

from . import figures as fg
from . import roles_tab
from . import theme as th
from .data import RecordingRow, UnsafePath, file_stamp, load_view, resolve_id, scan_recordings
from .projections import METHODS, ProjectionService
from . import server_guard as guard

ASSETS = Path(__file__).parent / "assets"
POLL_MS = 2000
PLAY_MS = 160
PROGRESS_MS = 300
NO_STEPS = "no steps recorded yet: the replay has just started (this view follows it)"


# ================================================================== layout
def _controls() -> html.Div:
    return html.Div(className="controls card", children=[
        html.Div("Projection", className="control-label"),
        dcc.RadioItems(id="method", value="pca", inline=True, className="pills",
                       options=[{"label": v, "value": k} for k, v in METHODS.items()]),
        html.Div(id="progress", className="progress"),
        html.Div("Colour by", className="control-label"),
        dcc.RadioItems(id="colour", value="cluster", inline=True, className="pills",
                       options=[{"label": v, "value": k} for k, v in fg.COLOUR_MODES.items()]),
        html.Div("Trail (last k steps)", className="control-label"),
        dcc.Slider(id="trail", min=0, max=30, step=1, value=8, marks={0: "0", 10: "10", 20: "20", 30: "30"},
                   className="trail-slider"),
        html.Div("Focus recording", className="control-label"),
        dcc.Dropdown(id="focus", options=[], value=None, clearable=False, className="dropdown",
                     placeholder="select a recording"),
    ])


def _browser() -> html.Div:
    head = html.Div(className="rec-row rec-head", children=[
        html.Span("checkpoint"), html.Span("task"), html.Span("series"), html.Span("seed"),
        html.Span("ep"), html.Span("won"), html.Span("len"), html.Span("return"), html.Span("status")])
    return html.Div(className="browser card", children=[
        html.Div(className="card-title", children=[html.Span("Recordings"), html.Span(id="rec-summary", className="muted")]),
        head,
        html.Div(id="rec-list", className="rec-list"),
    ])


def _graph(gid: str, height: int, cls: str = "") -> dcc.Graph:
    return dcc.Graph(id=gid, config=th.GRAPH_CONFIG, className=f"graph {cls}".strip(), style={"height": f"{height}px"},
                     figure=th.message_figure("select a recording", height=height))


def build_layout(root: Path) -> html.Div:
    transport = html.Div(className="transport card", children=[
        html.Button("▶ Play", id="play", n_clicks=0, className="play-btn"),
        html.Div(className="step-slider", children=[
            dcc.Slider(id="step", min=0, max=1, step=1, value=0, marks=None, updatemode="drag",
                       tooltip={"placement": "top", "always_visible": False})]),
        html.Div(className="step-readout", children=[
            html.Div(id="step-label", className="step-label", children="step 0 / 0"),
            html.Div(id="step-info", className="step-info muted")]),
        dcc.Checklist(id="follow", options=[{"label": " follow live", "value": "follow"}], value=["follow"],
                      className="follow", inputClassName="rec-input"),
    ])
    episode = html.Div(className="tab-body", children=[
        html.Div(className="grid-2", children=[
            html.Div(className="card", children=[_graph("role-graph", 470)]),
            html.Div(className="card", children=[
                _graph("map-graph", 470),
                dcc.Checklist(id="map-opts", value=["attention"], inline=True, className="map-opts",
                              inputClassName="rec-input",
                              options=[{"label": " attention of the inspected agent", "value": "attention"},
                                       {"label": " show dead units (faded)", "value": "dead"}])]),
        ]),
        html.Div(className="card", children=[_graph("timeline-graph", 330)]),
        html.Div(className="card inspector", children=[
            html.Div(className="card-title", children=[
                html.Span("Attention inspector"),
                html.Div(className="inspector-controls", children=[
                    html.Span("agent", className="muted"),
                    dcc.Dropdown(id="agent", options=[], value=0, clearable=False, className="dropdown small"),
                    html.Span("heads", className="muted"),
                    dcc.Dropdown(id="head", options=[{"label": "mean", "value": "mean"}], value="mean",
                                 clearable=False, className="dropdown small")])]),
            html.Div(className="grid-attn", children=[
                _graph("attn-heat", 380), _graph("attn-bars", 380),
                _graph("mixer-heat", 380), _graph("mixer-bars", 380)]),
        ]),
    ])
    fig3 = html.Div(className="tab-body", children=[
        html.Div(className="card", children=[
            html.P(className="muted note", children=(
                "The paper's Figure 3: the focus recording's role embeddings at the start, the middle and the end "
                "of the episode, in the same projection (pick t-SNE to match the paper). Dashed circles surround "
                "each role cluster; numbers are agents.")),
            _graph("fig3-graph", 430)])])
    compare = html.Div(className="tab-body", children=[
        html.Div(className="card", children=[
            html.Div(className="card-title", children=[
                html.Span("One projection over every selected recording"),
                html.Div(className="inspector-controls", children=[
                    dcc.RadioItems(id="compare-colour", value="task", inline=True, className="pills",
                                   options=[{"label": "task", "value": "task"},
                                            {"label": "checkpoint", "value": "checkpoint"},
                                            {"label": "recording", "value": "recording"},
                                            {"label": "cluster", "value": "cluster"},
                                            {"label": "matched role", "value": "matched"}]),
                    dcc.Checklist(id="compare-alive", value=[], className="follow", inputClassName="rec-input",
                                  options=[{"label": " alive agents only", "value": "alive"}])])]),
            _graph("compare-graph", 560)])])
    return html.Div(className="app", children=[
        html.Header(className="topbar", children=[
            html.Div(className="brand", children=[html.Span("mcrr", className="brand-mark"),
                                                  html.Span("role studio", className="brand-sub")]),
            html.Div(className="root muted", children=[html.Span("recordings: "), html.Code(str(root))]),
            html.Div(id="live-badge", className="live-badge"),
        ]),
        html.Div(id="alerts", className="alerts"),         # files the listing cannot read
        html.Div(id="focus-alerts", className="alerts"),   # the selection / focus recording
        html.Div(className="top-grid", children=[_browser(), _controls()]),
        transport,
        dcc.Tabs(id="tabs", value="episode", className="tabs", parent_className="tabs-parent", children=[
            dcc.Tab(label="Episode", value="episode", className="tab", selected_className="tab--selected",
                    children=episode),
            dcc.Tab(label="Figure 3 · early / middle / late", value="fig3", className="tab",
                    selected_className="tab--selected", children=fig3),
            dcc.Tab(label="Cross-task comparison", value="compare", className="tab",
                    selected_className="tab--selected", children=compare),
            dcc.Tab(label="Roles", value="roles", className="tab", selected_className="tab--selected",
                    children=roles_tab.roles_layout()),
        ]),
        dcc.Interval(id="poll", interval=POLL_MS, n_intervals=0),
        dcc.Interval(id="play-tick", interval=PLAY_MS, disabled=True),
        dcc.Interval(id="progress-tick", interval=PROGRESS_MS, disabled=True),
        dcc.Store(id="listing-sig"), dcc.Store(id="selected", data=[]), dcc.Store(id="version"),
        dcc.Store(id="proj"), dcc.Store(id="marker-sink"),
    ])


def _short(root, err) -> str:
    """An error line for the page: paths shown relative to the recordings root."""
    base = str(Path(root).resolve())
    return str(err).replace(base + "/", "").replace(base, ".")


# ================================================================== the recording browser
def _fmt_won(won):
    return "—" if won is None else ("✓" if won else "✗")


ROW = "rec-row"   # pattern-matching id type of a recording's row: {"type": ROW, "rid": <id>}


def _row(r: RecordingRow, selected: bool) -> html.Button:
    """One row of the browser: a toggle button (click to select / deselect)."""
    cls = "rec-btn" + (" selected" if selected else "")
    if r.error:
        return html.Button(id={"type": ROW, "rid": r.id}, className=cls, disabled=True, title=r.error, children=[
            html.Span(className="check"),
            html.Div(className="rec-row rec-row-error", children=[
                html.Span(r.id, className="rec-id"), html.Span("damaged or foreign file", className="badge badge-error")])])
    kind = r.task_kind or "?"
    status = html.Span(className="status", children=html.Span([html.Span(className="pulse"), "running"],
                                                               className="badge badge-live")
                       if r.status == "running" else html.Span(r.status, className="badge badge-done"))
    return html.Button(id={"type": ROW, "rid": r.id}, className=cls, title=r.id, n_clicks=0, children=[
        html.Span(className="check"),
        html.Div(className="rec-row", children=[
            html.Span(r.checkpoint, className="rec-ckpt"),
            html.Span([html.Span(r.task, className="rec-task"), html.Span(kind, className=f"badge badge-{kind}")]
                      + ([html.Span("rules", className="badge badge-rules", title=f"simulator rules: {r.rules}")]
                         if r.rules != "-" else [])),
            html.Span(r.series), html.Span(str(r.seed)), html.Span(str(r.episode)),
            html.Span(_fmt_won(None if r.status == "running" else r.won),
                      className="" if r.status == "running" else ("won-yes" if r.won else ("won-no" if r.won is False else ""))),
            html.Span(str(r.length)), html.Span("—" if r.ret is None else f"{r.ret:.2f}"), status])])


def refresh_recordings(root, n_intervals, selected, prev_sig):
    """Poll: list every trace under root (headers only). Outputs: the browser's rows, listing
    signature, error lines, summary, live badge and the selection (pruned to what still exists;
    the first recording is picked on the first load). Unchanged listing -> no_update everywhere."""
    rows = scan_recordings(root)
    # mtimes as strings: nanosecond integers exceed what JSON numbers keep exactly in the browser
    sig = [[r.id, str(r.mtime_ns), r.status, r.error or ""] for r in rows]
    if prev_sig is not None and sig == prev_sig:
        return (no_update,) * 6
    good = [r.id for r in rows if not r.error]
    sel = [s for s in (selected or []) if s in good]
    if prev_sig is None and not sel and good:
        sel = [good[0]]
    children = [_row(r, r.id in sel) for r in rows]
    errors = [html.Div(className="alert", children=[html.B("Cannot read "), r.error]) for r in rows if r.error]
    n_run = sum(1 for r in rows if r.status == "running" and not r.error)
    summary = f"{len(good)} recording{'s' if len(good) != 1 else ''}" + (f" · {len(rows) - len(good)} unreadable" if len(rows) > len(good) else "")
    if not rows:
        summary = "no traces yet — run `mcrr replay CKPT --task T` (this list refreshes by itself)"
    badge = [html.Span(className="pulse"), f"{n_run} live"] if n_run else []
    return children, sig, errors, summary, badge, (no_update if sel == (selected or []) and prev_sig is not None else sel)


def toggle_recording(root, clicked, selected):
    """A click on a row selects or deselects that recording (ids outside the root are refused)."""
    if not isinstance(clicked, str):
        return no_update
    try:
        resolve_id(root, clicked)
    except UnsafePath:
        return no_update
    sel = list(selected or [])
    if clicked not in sel and len(sel) >= guard.LIMITS.ids_per_request:
        return no_update   # at most LIMITS.ids_per_request at once (selection_version says so)
    return [s for s in sel if s != clicked] if clicked in sel else sel + [clicked]


def mark_rows(selected, row_ids):
    """Row classes that show the selection."""
    sel = set(selected or [])
    return [("rec-btn selected" if i.get("rid") in sel else "rec-btn") for i in (row_ids or [])]


def selection_version(root, selected, sig, prev):
    """The selected ids with their files' (mtime, size): changes when a selected trace is re-written."""
    ids, stamps, errors = [], [], []
    cap = guard.LIMITS.ids_per_request
    selected = selected if isinstance(selected, list) else []
    if len(selected) > cap:
        errors.append(f"{len(selected)} recordings selected; the first {cap} are shown (at most {cap} at once)")
        selected = selected[:cap]
    for rid in selected:
        try:
            stamps.append("%d:%d" % file_stamp(resolve_id(root, rid)))   # a string survives JSON exactly
            ids.append(rid)
        except (UnsafePath, OSError) as e:
            errors.append(_short(root, e))
    version = {"ids": ids, "stamps": stamps, "errors": errors}
    return no_update if version == prev else version


def focus_options(root, version, focus_prev):
    ids = (version or {}).get("ids", [])
    opts = []
    for rid in ids:
        try:
            label = load_view(resolve_id(root, rid)).label
        except (TraceError, UnsafePath) as e:
            label = f"{rid} (unreadable)"
        opts.append({"label": label, "value": rid})
    value = focus_prev if focus_prev in ids else (ids[0] if ids else None)
    return opts, value


def focus_meta(root, focus, version, step, follow, agent_prev, head_prev):
    """Step range, agent and head choices of the focus recording; follows a live one to its end."""
    alerts = [html.Div(className="alert", children=e) for e in (version or {}).get("errors", [])]
    if not focus:
        return 1, None, 0, [], 0, [{"label": "mean", "value": "mean"}], "mean", alerts
    try:
        view = load_view(resolve_id(root, focus))
    except (TraceError, UnsafePath) as e:
        alerts.append(html.Div(className="alert", children=_short(root, e)))
        return 1, None, 0, [], 0, [{"label": "mean", "value": "mean"}], "mean", alerts
    last = max(view.T - 1, 0)
    every = max(10, int(round(last / 6 / 10.0)) * 10) if last else 1
    marks = {k: str(k) for k in range(0, last + 1, every)}
    marks[last] = str(last)
    step = 0 if step is None else int(step)
    if view.running and follow and "follow" in follow:
        step = last
    step = min(max(step, 0), last)
    agents = [{"label": view.agent_label(i), "value": i} for i in range(view.N)]
    agent = agent_prev if isinstance(agent_prev, int) and 0 <= agent_prev < view.N else 0
    heads = [{"label": "mean", "value": "mean"}] + [{"label": f"head {h}", "value": str(h)} for h in range(view.n_heads)] \
        + [{"label": "all heads", "value": "all"}]
    head = head_prev if head_prev in [h["value"] for h in heads] else "mean"
    return last, marks, step, agents, agent, heads, head, alerts


# ================================================================== projection (with progress)
def _progress_children(st) -> list:
    name = METHODS.get(st.method, st.method)
    if st.state == "empty":
        return [html.Span("select a recording to project", className="muted")]
    if st.state == "error":
        return [html.Div(st.error or "projection failed", className="progress-error")]
    if st.state == "ready":
        p = st.projection
        how = "loaded from the cache file" if p.source == "disk cache" else f"fitted in {p.seconds:.2f} s"
        return [html.Div(className="bar done", children=html.Div(className="fill", style={"width": "100%"})),
                html.Span(f"{name} ready · {p.n_points:,} points · {how}", className="muted")]
    width = f"{100 * st.fraction:.0f}%" if st.fraction is not None else None
    fill = html.Div(className="fill", style={"width": width}) if width else html.Div(className="fill indeterminate")
    extra = " · showing the previous fit meanwhile" if st.state == "stale" else ""
    return [html.Div(className="bar", children=fill),
            html.Span(f"{name}: {st.phase} · {st.elapsed:.1f} s{extra}", className="progress-text")]


def projection_status(service: ProjectionService, root, version, method, tick, prev):
    """Ask for the joint projection of the selected recordings; report progress until ready."""
    st = service.request(root, (version or {}).get("ids", []), method or "pca")
    if st.error:
        st.error = _short(root, st.error)
    store = st.as_store()
    busy = st.state in ("running", "queued", "stale")
    return (no_update if store == prev else store), _progress_children(st), not busy


def _projected(service, root, proj, focus):
    """(view, coords [T,N,2], projection, note) for the focus recording, or an error string."""
    if not focus:
        return "select a recording"
    try:
        view = load_view(resolve_id(root, focus))
    except (TraceError, UnsafePath) as e:
        return _short(root, e)
    if view.T == 0:
        return NO_STEPS
    p = service.get((proj or {}).get("shown"))
    if p is None:
        state = (proj or {}).get("state")
        if state == "error":
            return (proj or {}).get("error") or "projection failed"
        return f"fitting {METHODS.get((proj or {}).get('method'), '')}… (progress on the right)"
    coords = p.for_id(focus)
    if coords is None:
        return "the focus recording is not in the current projection"
    note = ""
    if coords.shape[0] < view.T:
        note = f"projection covers steps 0–{coords.shape[0] - 1}; refitting"
    return view, coords, p, note


# ================================================================== step-dependent views
def step_views(service, root, step, proj, focus, colour, trail, agent, head, map_opts):
    """Everything that changes with the step. Outputs: role figure, map, entity attention bars,
    mixer bars, step label, step info. (The step markers of the three time plots are moved in
    the browser by assets/step_marker.js, without a server round trip or a heatmap redraw.)"""
    step = int(step or 0)
    try:
        view = load_view(resolve_id(root, focus)) if focus else None
    except (TraceError, UnsafePath) as e:
        msg = th.message_figure(_short(root, e), error=True)
        return msg, msg, msg, msg, "step —", ""
    if view is None or view.T == 0:
        msg = th.message_figure("select a recording" if view is None else NO_STEPS)
        return msg, msg, msg, msg, "step —", ""
    s = min(max(step, 0), view.T - 1)
    agent = agent if isinstance(agent, int) and 0 <= agent < view.N else 0
    head = guard.head_choice(head, view.n_heads)
    got = _projected(service, root, proj, focus)
    plane_q = None
    if isinstance(got, str):
        role = th.message_figure(got, title="Role evolution", error="failed" in got or "refused" in got)
    else:
        _, coords, p, note = got
        plane_q = roles_tab.step_plane_silhouette(coords, view.cluster, s)
        role = fg.role_figure(view, coords, s, colour or "cluster", int(trail or 0), extent=p.extent,
                              highlight=agent, method=METHODS.get(p.method, p.method), note=note)
    opts = map_opts or []
    att = fg.head_weights(view.ent_att[s, agent], view.ent_att_mean[s, agent], head if head != "all" else "mean")
    map_fig = fg.map_figure(view, s, attention=att if "attention" in opts else None, agent=agent,
                            show_dead="dead" in opts)
    bars = fg.attention_bars(view, agent, head or "mean", s)
    mbars = fg.mixer_bars(view, agent, s)
    label = f"step {s} / {view.T - 1}"
    n_alive = int(view.alive[s, :view.N].sum()), int(view.alive[s, view.N:].sum())
    q = view.quality[s]
    to_go = "" if view.return_to_go is None else f" (discounted return to go {view.return_to_go[s]:.2f})"
    info = [f"{n_alive[0]} vs {n_alive[1]} alive · reward {view.reward[s]:.3f} · Q_tot {view.q_tot[s]:.2f}{to_go} · "
            f"silhouette {'—' if not np.isfinite(q) else f'{q:.2f}'} in {view.cluster_symbol}"
            + ("" if plane_q is None else f", {'—' if not np.isfinite(plane_q) else f'{plane_q:.2f}'} in the plane")]
    if view.running:
        info.append(html.Span(" · live", className="live-inline"))
    return role, map_fig, bars, mbars, label, info


def episode_views(root, focus, agent, head, version):
    """The whole-episode time plots of the focus recording: cluster timeline, entity and mixer
    attention heatmaps of the inspected agent."""
    if not focus:
        msg = th.message_figure("select a recording")
        return msg, msg, msg
    try:
        view = load_view(resolve_id(root, focus))
    except (TraceError, UnsafePath) as e:
        msg = th.message_figure(_short(root, e), error=True)
        return msg, msg, msg
    if view.T == 0:
        msg = th.message_figure(NO_STEPS)
        return msg, msg, msg
    agent = agent if isinstance(agent, int) and 0 <= agent < view.N else 0
    head = guard.head_choice(head, view.n_heads)
    return fg.timeline_figure(view), fg.attention_heatmap(view, agent, head or "mean"), fg.mixer_heatmap(view, agent)


def figure3_view(service, root, proj, focus, colour):
    got = _projected(service, root, proj, focus)
    if isinstance(got, str):
        return th.message_figure(got, title="Figure 3", height=430)
    view, coords, p, _ = got
    return fg.figure3(view, coords, colour or "cluster", extent=p.extent, method=METHODS.get(p.method, p.method))


def compare_view(service, root, proj, mode, alive_only):
    p = service.get((proj or {}).get("shown"))
    if p is None:
        return th.message_figure("select two or more recordings (a source and an unseen task, or two checkpoints)",
                                 title="Cross-task comparison", height=560)
    views, coords = [], []
    for rid, c in zip(p.ids, p.coords):
        try:
            v = load_view(resolve_id(root, rid))
        except (TraceError, UnsafePath):
            continue
        T = min(v.T, c.shape[0])   # a live recording may have grown past a stale projection
        if T > 0:
            views.append(v)
            coords.append(c[:T])
    if not views:
        return th.message_figure("no readable recording selected", height=560, error=True)
    caption = None
    if mode == "matched":          # clusters renumbered to roles matched across the recordings
        views, caption = roles_tab.with_matched_roles(views, METHODS.get(p.method, p.method))
        mode = "cluster"
    return fg.compare_figure(views, coords, mode or "task", METHODS.get(p.method, p.method), extent=p.extent,
                             alive_only="alive" in (alive_only or []), caption=caption)


# ================================================================== play
def toggle_play(n_clicks, tick_disabled):
    """Play/pause: a click flips whether the play interval ticks."""
    if not n_clicks:
        return True, "▶ Play", "play-btn"
    start = bool(tick_disabled)  # it was paused: start playing
    return (not start), ("❚❚ Pause" if start else "▶ Play"), ("play-btn playing" if start else "play-btn")


def advance_step(n_intervals, step, max_step):
    step, max_step = int(step or 0), int(max_step or 0)
    return 0 if step >= max_step else step + 1


# ================================================================== app
def register_callbacks(app: dash.Dash, root: Path, service: ProjectionService) -> None:
    def cb(*deps, **kw):
        return app.callback(*deps, **kw)

    cb(Output("rec-list", "children"), Output("listing-sig", "data"), Output("alerts", "children"),
       Output("rec-summary", "children"), Output("live-badge", "children"), Output("selected", "data"),
       Input("poll", "n_intervals"), State("selected", "data"), State("listing-sig", "data"))(
        lambda n, sel, sig: refresh_recordings(root, n, sel, sig))

    def on_row_click(n_clicks, selected):
        trig = dash.ctx.triggered_id
        if not isinstance(trig, dict) or not any(n_clicks or []):
            return no_update   # rows (re)drawn, not clicked
        hit = [n for i, n in zip(dash.ctx.inputs_list[0], n_clicks) if i["id"] == trig]
        if not hit or not hit[0]:
            return no_update
        return toggle_recording(root, trig.get("rid"), selected)

    cb(Output("selected", "data", allow_duplicate=True), Input({"type": ROW, "rid": ALL}, "n_clicks"),
       State("selected", "data"), prevent_initial_call=True)(on_row_click)
    cb(Output({"type": ROW, "rid": ALL}, "className"), Input("selected", "data"),
       State({"type": ROW, "rid": ALL}, "id"))(mark_rows)
    cb(Output("version", "data"), Input("selected", "data"), Input("listing-sig", "data"), State("version", "data"))(
        lambda sel, sig, prev: selection_version(root, sel, sig, prev))
    cb(Output("focus", "options"), Output("focus", "value"), Input("version", "data"), State("focus", "value"))(
        lambda v, f: focus_options(root, v, f))
    cb(Output("step", "max"), Output("step", "marks"), Output("step", "value"), Output("agent", "options"),
       Output("agent", "value"), Output("head", "options"), Output("head", "value"),
       Output("focus-alerts", "children"),
       Input("focus", "value"), Input("version", "data"), State("step", "value"), State("follow", "value"),
       State("agent", "value"), State("head", "value"), prevent_initial_call=True)(
        lambda f, v, s, fo, a, h: focus_meta(root, f, v, s, fo, a, h))
    cb(Output("proj", "data"), Output("progress", "children"), Output("progress-tick", "disabled"),
       Input("version", "data"), Input("method", "value"), Input("progress-tick", "n_intervals"),
       State("proj", "data"))(
        lambda v, m, t, prev: projection_status(service, root, v, m, t, prev))
    cb(Output("role-graph", "figure"), Output("map-graph", "figure"), Output("attn-bars", "figure"),
       Output("mixer-bars", "figure"), Output("step-label", "children"), Output("step-info", "children"),
       Input("step", "value"), Input("proj", "data"), Input("focus", "value"), Input("colour", "value"),
       Input("trail", "value"), Input("agent", "value"), Input("head", "value"), Input("map-opts", "value"),
       prevent_initial_call=True)(
        lambda *a: step_views(service, root, *a))
    app.clientside_callback(ClientsideFunction(namespace="mcrr", function_name="markStep"),
                            Output("marker-sink", "data"), Input("step", "value"))
    cb(Output("timeline-graph", "figure"), Output("attn-heat", "figure"), Output("mixer-heat", "figure"),
       Input("focus", "value"), Input("agent", "value"), Input("head", "value"), Input("version", "data"))(
        lambda *a: episode_views(root, *a))
    cb(Output("fig3-graph", "figure"), Input("proj", "data"), Input("focus", "value"), Input("colour", "value"))(
        lambda *a: figure3_view(service, root, *a))
    cb(Output("compare-graph", "figure"), Input("proj", "data"), Input("compare-colour", "value"),
       Input("compare-alive", "value"))(
        lambda *a: compare_view(service, root, *a))
    cb(Output("play-tick", "disabled"), Output("play", "children"), Output("play", "className"),
       Input("play", "n_clicks"), State("play-tick", "disabled"))(toggle_play)
    cb(Output("step", "value", allow_duplicate=True), Input("play-tick", "n_intervals"), State("step", "value"),
       State("step", "max"), prevent_initial_call=True)(advance_step)


def create_app(recordings_root, service: ProjectionService | None = None, host: str = "127.0.0.1",
               allow_hosts=()) -> dash.Dash:
    """The Dash app serving the traces under `recordings_root` (and nothing else), answering
    requests whose Host names `host` (the address it is bound to) or one of allow_hosts;
    requests pass server_guard's checks."""
    root = Path(recordings_root).expanduser().resolve()
    app = dash.Dash(__name__, assets_folder=str(ASSETS), title="mcrr · role studio", update_title=None,
                    suppress_callback_exceptions=False)
    app.layout = build_layout(root)
    app._mcrr_service = service or ProjectionService()
    app._mcrr_root = root
    register_callbacks(app, root, app._mcrr_service)
    roles_tab.register(app, root, app._mcrr_service)
    guard.install_request_guard(app, bind_host=host, extra_hosts=allow_hosts)
    return app


def run_dashboard(recordings: str, host: str = "127.0.0.1", port: int = 8050, debug: bool = False,
                  allow_hosts=()) -> None:
    """Serve the dashboard (127.0.0.1 unless a host is given) until interrupted or sent SIGTERM."""
    root = Path(recordings).expanduser()
    if not root.is_dir():
        raise SystemExit(f"mcrr dashboard: recordings folder {root} does not exist "
                         f"(make one with `mcrr replay CKPT --task T --out {root}`)")
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise SystemExit(f"mcrr dashboard: port {port!r} is not a TCP port (1-65535)")
    guard.warn_if_exposed(host, root.resolve())
    app = create_app(root, host=host, allow_hosts=allow_hosts)
    guard.install_stop_handlers("mcrr dashboard")
    print(f"mcrr dashboard: serving {root.resolve()} at http://{host}:{port}/  (Ctrl+C to stop)", flush=True)
    app.run(host=host, port=int(port), debug=bool(debug), use_reloader=False)


if __name__ == "__main__":  # python -m viz_app.dashboard.app RECORDINGS
    import sys
    run_dashboard(sys.argv[1] if len(sys.argv) > 1 else "recordings")
