"""The role-analysis dashboard: layout and callbacks.

    from viz_app.dashboard.app import create_app, run_dashboard
    run_dashboard("recordings")                     # http://127.0.0.1:8050

Every callback is a plain module-level function (first argument: the recordings root, or the
projection service) registered on the app by `register_callbacks`, so tests call them directly.
Ids of recordings that come back from the page are resolved by `data.resolve_id`, which refuses
anything outside the recordings root.

The flow: a 2 s poll lists the traces (headers only) -> the selection's version (ids + mtimes)
-> focus recording and step range, and the projection request (background fit with progress)
-> the episode's per-step tables (step_data.py: role plot, map and step line of every step; the
inspected agent's attention lines and bars), from which assets/step_view.js draws each step in the
browser without a server round trip, and moves the step markers of the time plots
(assets/step_marker.js). The layout itself carries the first step's figures (step_views). Every control starts at its value from the page's URL (url_state);
assets/page.js writes the URL back as the user acts, and owns the page-wide keys, Play (one step
per drawn frame, so a slow machine plays slower instead of queueing) and the figure downloads.
Clicks on an agent in the map, the role plot, the timeline or the attention heatmap select it
everywhere; box / lasso in the role plot or the cross-task plot selects agent-steps, which the
timeline outlines, the page lists and "export CSV" writes (selection.py).
"""

from __future__ import annotations

import argparse
import os
from collections import OrderedDict
from pathlib import Path

import dash
import flask
from dash import ALL, ClientsideFunction, Input, Output, State, dcc, html, no_update

from mcrr_core.replay.trace import TraceError

from . import figures as fg
from . import roles_tab
from . import server_guard as guard
from . import step_data as sd
from . import theme as th
from .data import RecordingRow, RecordingView, UnsafePath, file_stamp, load_view, resolve_id, scan_recordings
from .projections import METHODS, ProjectionService
from .selection import describe_selection, parse_selected_points, selection_csv
from .url_state import parse_query

ASSETS = Path(__file__).parent / "assets"
POLL_MS = 2000
DEFERRED_META = "mcrr-deferred"  # layout.meta of a placeholder the first frame shows (deferred_figures.js)
PLAY_MS = 100  # Play asks for a step this often (10 a second; assets/page.js)
PROGRESS_MS = 300
TAB_VALUES = ("episode", "fig3", "compare")
# downloads of each figure (assets/page.js, Plotly.downloadImage): (width, height) of the layout in
# px, and the PNG's scale. Figure 3 is laid out at publication size: 700 x 260 px drawn at scale 3 is
# 2100 x 780 px, 7 x 2.6 inches at 300 dpi (a two-column figure), on a white background.
EXPORT_SIZE = {
    "role-graph": (900, 700, 2),
    "map-graph": (900, 700, 2),
    "timeline-graph": (1400, 500, 2),
    "attn-heat": (1200, 600, 2),
    "attn-bars": (700, 600, 2),
    "mixer-heat": (1200, 600, 2),
    "mixer-bars": (700, 600, 2),
    "fig3-graph": (700, 260, 3),
    "compare-graph": (1200, 800, 2),
}
PUBLICATION = ("fig3-graph",)  # exported on a light background
NO_STEPS = "no steps recorded yet: the replay has just started (this view follows it)"


# ================================================================== layout
def _controls(q: dict) -> html.Div:
    return html.Div(
        className="controls card",
        children=[
            html.Div("Projection", className="control-label"),
            dcc.RadioItems(
                id="method",
                value=q["projection"],
                inline=True,
                className="pills",
                options=[{"label": v, "value": k} for k, v in METHODS.items()],
            ),
            html.Div(id="progress", className="progress"),
            html.Div("Colour by", className="control-label"),
            dcc.RadioItems(
                id="colour",
                value=q["colour"],
                inline=True,
                className="pills",
                options=[{"label": v, "value": k} for k, v in fg.COLOUR_MODES.items()],
            ),
            html.Div("Trail (last k steps)", className="control-label"),
            dcc.Slider(
                id="trail",
                min=0,
                max=30,
                step=1,
                value=q["window"],
                marks={0: "0", 10: "10", 20: "20", 30: "30"},
                className="trail-slider",
            ),
            html.Div("Focus recording", className="control-label"),
            dcc.Dropdown(
                id="focus",
                options=[],
                value=q["focus"],
                clearable=False,
                className="dropdown",
                placeholder="select a recording",
            ),
            html.Div("keys: ← → step · space play · [ ] previous / next recording", className="muted keys-hint"),
        ],
    )


def _browser() -> html.Div:
    head = html.Div(
        className="rec-row rec-head",
        children=[
            html.Span("checkpoint"),
            html.Span("task"),
            html.Span("series"),
            html.Span("seed"),
            html.Span("ep"),
            html.Span("won"),
            html.Span("len"),
            html.Span("return"),
            html.Span("status"),
        ],
    )
    return html.Div(
        className="browser card",
        children=[
            html.Div(
                className="card-title",
                children=[html.Span("Recordings"), html.Span(id="rec-summary", className="muted")],
            ),
            head,
            html.Div(id="rec-list", className="rec-list"),
        ],
    )


SELECTABLE = ("role-graph", "compare-graph")  # box / lasso select agent-steps in these


def _tab(label: str, value: str, children) -> dcc.Tab:
    return dcc.Tab(label=label, value=value, className="tab", selected_className="tab--selected", children=children)


def _graph(gid: str, height: int, cls: str = "") -> html.Div:
    """A graph with its SVG / PNG download buttons (fixed size, EXPORT_SIZE)."""
    config = dict(th.GRAPH_CONFIG)
    if gid in SELECTABLE:
        config["modeBarButtonsToRemove"] = [
            b for b in config["modeBarButtonsToRemove"] if b not in ("lasso2d", "select2d")
        ]
    w, h, scale = EXPORT_SIZE.get(gid, (1200, 700, 2))
    config["toImageButtonOptions"] = {"format": "png", "width": w, "height": h, "scale": scale, "filename": gid}
    theme = "light" if gid in PUBLICATION else "dark"
    buttons = [
        html.Button(
            fmt.upper(),
            className="dl-btn",
            title=f"download as {fmt.upper()}, "
            + (f"{w} x {h} px" if fmt == "svg" else f"{w * scale} x {h * scale} px"),
            **{
                "data-graph": gid,
                "data-format": fmt,
                "data-width": str(w),
                "data-height": str(h),
                "data-scale": str(scale),
                "data-theme": theme,
            },
        )
        for fmt in ("svg", "png")
    ]
    return html.Div(
        className="graph-wrap",
        children=[
            html.Div(className="dl", children=buttons),
            dcc.Graph(
                id=gid,
                config=config,
                className=f"graph {cls}".strip(),
                style={"height": f"{height}px"},
                figure=th.message_figure("select a recording", height=height),
            ),
        ],
    )


def _page_query() -> str | None:
    """The page's URL, as the browser sends it with the layout request (its Referer)."""
    if not flask.has_request_context():
        return None
    return flask.request.referrer


def build_layout(root: Path, query: str | None = None, service: ProjectionService | None = None) -> html.Div:
    """The page, every control at its value from the URL `query`. With a projection service the
    layout also carries what the first callbacks would compute (listing, selection, focus, step
    range, projection, the episode views): the first plot then needs no callback round trip."""
    q = parse_query(query, methods=tuple(METHODS), colours=tuple(fg.COLOUR_MODES), tabs=TAB_VALUES)
    page = _page(root, q)
    if service is not None:
        _apply_props(page, initial_props(root, service, q))
    return page


def _apply_props(component, props: dict) -> None:
    """Set {component id: {prop: value}} on the components of a layout tree."""
    cid = getattr(component, "id", None)
    if isinstance(cid, str) and cid in props:
        for k, v in props[cid].items():
            setattr(component, k, v)
    kids = getattr(component, "children", None)
    for k in kids if isinstance(kids, (list, tuple)) else [kids]:
        if hasattr(k, "to_plotly_json"):
            _apply_props(k, props)


def initial_props(root, service: ProjectionService, q: dict) -> dict:
    """What the load-time callback chain would produce, computed by the same functions."""
    rows, sig, errors, summary, badge, selected = refresh_recordings(root, 0, q["rec"], None)
    selected = q["rec"] if selected is no_update else selected
    version = selection_version(root, selected, sig, None)
    opts, focus = focus_options(root, version, q["focus"])
    out = {
        "rec-list": {"children": rows},
        "listing-sig": {"data": sig},
        "alerts": {"children": errors},
        "rec-summary": {"children": summary},
        "live-badge": {"children": badge},
        "selected": {"data": selected},
        "version": {"data": version},
        "focus": {"options": opts, "value": focus},
    }
    if not focus:
        return out
    last, marks, step, agents, agent, heads, head, alerts = focus_meta(
        root, focus, version, q["step"], ["follow"], q["agent"], q["heads"]
    )
    out.update(
        {
            "step": {"max": last, "marks": marks, "value": step},
            "agent": {"options": agents, "value": agent},
            "head": {"options": heads, "value": head},
            "focus-alerts": {"children": alerts},
        }
    )
    proj, progress, tick_off = projection_status(service, root, version, q["projection"], 0, None)
    out.update({"proj": {"data": proj}, "progress": {"children": progress}, "progress-tick": {"disabled": tick_off}})
    role, map_fig, bars, mbars, label, info = step_views(
        service, root, step, proj, focus, q["colour"], q["window"], agent, head, ["attention"]
    )
    timeline, heat, mixer = episode_views(root, focus, agent, head, version)
    out["role-graph"] = {"figure": role}
    out["map-graph"] = {"figure": map_fig}
    # the plots below the role plot and the map are drawn right after the page's first frame
    # (assets/deferred_figures.js): drawn with the layout, they would hold its first paint for
    # their ~250 ms of Plotly work
    deferred = {
        "attn-bars": bars,
        "mixer-bars": mbars,
        "timeline-graph": timeline,
        "attn-heat": heat,
        "mixer-heat": mixer,
    }
    for gid, fig in deferred.items():
        height = (fig.get("layout") or {}).get("height") if isinstance(fig, dict) else None
        placeholder = th.message_figure("drawing…", height=height)
        placeholder["layout"]["meta"] = DEFERRED_META
        out[gid] = {"figure": placeholder}
    out["deferred-figures"] = {"data": deferred}
    out["map-legend"] = {"children": map_legend(root, focus)}
    out["step-label"] = {"children": label}
    out["step-info"] = {"children": info}
    return out


def _page(root: Path, q: dict) -> html.Div:
    transport = html.Div(
        className="transport card",
        children=[
            html.Button("▶ Play", id="play", n_clicks=0, className="play-btn"),
            html.Div(
                className="step-slider",
                children=[
                    dcc.Slider(
                        id="step",
                        min=0,
                        max=max(1, q["step"] or 0),
                        step=1,
                        value=q["step"] or 0,
                        marks=None,
                        updatemode="drag",
                        tooltip={"placement": "top", "always_visible": False},
                    )
                ],
            ),
            html.Div(
                className="step-readout",
                children=[
                    html.Div(id="step-label", className="step-label", children="step 0 / 0"),
                    html.Div(id="step-info", className="step-info muted"),
                ],
            ),
            dcc.Checklist(
                id="follow",
                options=[{"label": " follow live", "value": "follow"}],
                value=["follow"],
                className="follow",
                inputClassName="rec-input",
            ),
        ],
    )
    episode = html.Div(
        className="tab-body",
        children=[
            html.Div(
                className="grid-2",
                children=[
                    html.Div(
                        className="card",
                        children=[
                            _graph("role-graph", 470),
                            html.Div(
                                className="selection-bar",
                                children=[
                                    html.Div(
                                        id="selection-list",
                                        className="selection-list muted",
                                        children="box or lasso points (toolbar) to select agent-steps",
                                    ),
                                    html.Button(
                                        "export CSV",
                                        id="export-csv",
                                        n_clicks=0,
                                        className="small-btn",
                                        title="the selected agent-steps (or, with none selected, every step of the focus "
                                        "recording): 2-D coordinates, cluster, role name and profile fields",
                                    ),
                                    dcc.Download(id="download-csv"),
                                ],
                            ),
                        ],
                    ),
                    html.Div(
                        className="card",
                        children=[
                            _graph("map-graph", 470),
                            html.Div(id="map-legend", className="map-legend"),
                            dcc.Checklist(
                                id="map-opts",
                                value=["attention"],
                                inline=True,
                                className="map-opts",
                                inputClassName="rec-input",
                                options=[
                                    {"label": " attention of the inspected agent", "value": "attention"},
                                    {"label": " show dead units (faded)", "value": "dead"},
                                ],
                            ),
                        ],
                    ),
                ],
            ),
            html.Div(className="card", children=[_graph("timeline-graph", 330)]),
            html.Div(
                className="card inspector",
                children=[
                    html.Div(
                        className="card-title",
                        children=[
                            html.Span("Attention inspector"),
                            html.Div(
                                className="inspector-controls",
                                children=[
                                    html.Span("agent", className="muted"),
                                    dcc.Dropdown(
                                        id="agent",
                                        value=q["agent"],
                                        clearable=False,
                                        className="dropdown small",
                                        options=[]
                                        if q["agent"] is None
                                        else [{"label": f"agent {q['agent']}", "value": q["agent"]}],
                                    ),
                                    html.Span("heads", className="muted"),
                                    dcc.Dropdown(
                                        id="head",
                                        options=[{"label": "mean", "value": "mean"}]
                                        + (
                                            [{"label": q["heads"], "value": q["heads"]}] if q["heads"] != "mean" else []
                                        ),
                                        value=q["heads"],
                                        clearable=False,
                                        className="dropdown small",
                                    ),
                                ],
                            ),
                        ],
                    ),
                    html.Div(
                        className="grid-attn",
                        children=[
                            _graph("attn-heat", 380),
                            _graph("attn-bars", 380),
                            _graph("mixer-heat", 380),
                            _graph("mixer-bars", 380),
                        ],
                    ),
                ],
            ),
        ],
    )
    fig3 = html.Div(
        className="tab-body",
        children=[
            html.Div(
                className="card",
                children=[
                    html.P(
                        className="muted note",
                        children=(
                            "The paper's Figure 3: the focus recording's role embeddings at the start, the middle and the end "
                            "of the episode, in the same projection (pick t-SNE to match the paper). Dashed circles surround "
                            "each role cluster; numbers are agents."
                        ),
                    ),
                    _graph("fig3-graph", 430),
                ],
            )
        ],
    )
    compare = html.Div(
        className="tab-body",
        children=[
            html.Div(
                className="card",
                children=[
                    html.Div(
                        className="card-title",
                        children=[
                            html.Span("One projection over every selected recording"),
                            html.Div(
                                className="inspector-controls",
                                children=[
                                    dcc.RadioItems(
                                        id="compare-colour",
                                        value=q["compare"],
                                        inline=True,
                                        className="pills",
                                        options=[
                                            {"label": "task", "value": "task"},
                                            {"label": "checkpoint", "value": "checkpoint"},
                                            {"label": "recording", "value": "recording"},
                                            {"label": "cluster", "value": "cluster"},
                                            {"label": "matched role", "value": "matched"},
                                        ],
                                    ),
                                    dcc.Checklist(
                                        id="compare-alive",
                                        value=[],
                                        className="follow",
                                        inputClassName="rec-input",
                                        options=[{"label": " alive agents only", "value": "alive"}],
                                    ),
                                ],
                            ),
                        ],
                    ),
                    _graph("compare-graph", 560),
                    html.Div(  # the same selection summary as the Episode tab's, for a lasso here
                        id="compare-selection-list",
                        className="selection-list muted",
                        style={"marginTop": "8px"},
                        children="box or lasso points (toolbar) to select agent-steps",
                    ),
                ],
            )
        ],
    )
    return html.Div(
        className="app",
        children=[
            html.Header(
                className="topbar",
                children=[
                    html.Div(
                        className="brand",
                        children=[
                            html.Span("mcrr", className="brand-mark"),
                            html.Span("role studio", className="brand-sub"),
                        ],
                    ),
                    html.Div(className="root muted", children=[html.Span("recordings: "), html.Code(str(root))]),
                    html.Div(id="live-badge", className="live-badge"),
                ],
            ),
            html.Div(id="alerts", className="alerts"),  # files the listing cannot read
            html.Div(id="focus-alerts", className="alerts"),  # the selection / focus recording
            html.Div(className="top-grid", children=[_browser(), _controls(q)]),
            transport,
            dcc.Tabs(
                id="tabs",
                value=q["tab"],
                className="tabs",
                parent_className="tabs-parent",
                children=[
                    _tab("Episode", "episode", episode),
                    _tab("Figure 3 · early / middle / late", "fig3", fig3),
                    _tab("Cross-task comparison", "compare", compare),
                    _tab("Roles", "roles", roles_tab.roles_layout()),
                ],
            ),
            dcc.Interval(id="poll", interval=POLL_MS, n_intervals=0),
            dcc.Interval(id="progress-tick", interval=PROGRESS_MS, disabled=True),
            # each interval's ticks go to the server one at a time (assets/paced_poll.js)
            dcc.Store(id="poll-ask"),
            dcc.Store(id="poll-answered"),
            dcc.Store(id="progress-tick-ask"),
            dcc.Store(id="progress-tick-answered"),
            dcc.Store(id="listing-sig"),
            dcc.Store(id="selected", data=q["rec"]),
            dcc.Store(id="version"),
            dcc.Store(id="proj"),
            dcc.Store(id="url-sink"),
            dcc.Store(id="paused", data=True),
            dcc.Store(id="selection", data={"points": []}),
            dcc.Store(id="episode-data"),  # per-step tables of the focus recording (step_data.py)
            dcc.Store(id="agent-data"),  # the inspected agent's, per step
            # bumped (dash_clientside.set_props) when either table arrives: the step view redraws
            dcc.Store(id="tables-rev"),
            dcc.Store(id="tables-sink"),
            dcc.Store(id="deferred-figures"),  # the first load's figures below the fold (initial_props)
            dcc.Store(id="deferred-sink"),
            html.Div(id="play-config", style={"display": "none"}, **{"data-play-ms": str(PLAY_MS)}),
        ],
    )


def _short(root, err) -> str:
    """An error line for the page: paths shown relative to the recordings root."""
    base = str(Path(root).resolve())
    return str(err).replace(base + "/", "").replace(base, ".")


# ================================================================== the recording browser
def _fmt_won(won):
    return "—" if won is None else ("✓" if won else "✗")


ROW = "rec-row"  # pattern-matching id type of a recording's row: {"type": ROW, "rid": <id>}


def _row(r: RecordingRow, selected: bool) -> html.Button:
    """One row of the browser: a toggle button (click to select / deselect)."""
    cls = "rec-btn" + (" selected" if selected else "")
    if r.error:
        return html.Button(
            id={"type": ROW, "rid": r.id},
            className=cls,
            disabled=True,
            title=r.error,
            children=[
                html.Span(className="check"),
                html.Div(
                    className="rec-row rec-row-error",
                    children=[
                        html.Span(r.id, className="rec-id"),
                        html.Span("damaged or foreign file", className="badge badge-error"),
                    ],
                ),
            ],
        )
    kind = r.task_kind or "?"
    status = html.Span(
        className="status",
        children=html.Span([html.Span(className="pulse"), "running"], className="badge badge-live")
        if r.status == "running"
        else html.Span(r.status, className="badge badge-done"),
    )
    return html.Button(
        id={"type": ROW, "rid": r.id},
        className=cls,
        title=r.id,
        n_clicks=0,
        children=[
            html.Span(className="check"),
            html.Div(
                className="rec-row",
                children=[
                    html.Span(r.checkpoint, className="rec-ckpt"),
                    html.Span(
                        [html.Span(r.task, className="rec-task"), html.Span(kind, className=f"badge badge-{kind}")]
                        + (
                            [html.Span("rules", className="badge badge-rules", title=f"simulator rules: {r.rules}")]
                            if r.rules != "-"
                            else []
                        ),
                        className="rec-task-cell",
                    ),
                    html.Span(r.series),
                    html.Span(str(r.seed)),
                    html.Span(str(r.episode)),
                    html.Span(
                        _fmt_won(None if r.status == "running" else r.won),
                        className=""
                        if r.status == "running"
                        else ("won-yes" if r.won else ("won-no" if r.won is False else "")),
                    ),
                    html.Span(str(r.length)),
                    html.Span("—" if r.ret is None else f"{r.ret:.2f}"),
                    status,
                ],
            ),
        ],
    )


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
    summary = f"{len(good)} recording{'s' if len(good) != 1 else ''}" + (
        f" · {len(rows) - len(good)} unreadable" if len(rows) > len(good) else ""
    )
    if not rows:
        summary = (
            f"no traces yet — run `mcrr replay CKPT --task T --out {Path(root) / 'NAME'}` "
            "(this list refreshes by itself)"
        )
    badge = [html.Span(className="pulse"), f"{n_run} live"] if n_run else []
    return (
        children,
        sig,
        errors,
        summary,
        badge,
        (no_update if sel == (selected or []) and prev_sig is not None else sel),
    )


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
        return no_update  # at most LIMITS.ids_per_request at once (selection_version says so)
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
            mtime_ns, size = file_stamp(resolve_id(root, rid))
            stamps.append(f"{mtime_ns:d}:{size:d}")  # a string survives JSON exactly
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
        except (TraceError, UnsafePath):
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
    marks = slider_marks(last)
    step = 0 if step is None else int(step)
    if view.running and follow and "follow" in follow:
        step = last
    step = min(max(step, 0), last)
    agents = [
        {
            "label": view.agent_label(i) + ("" if view.death_step(i) is None else f" · † step {view.death_step(i)}"),
            "value": i,
        }
        for i in range(view.N)
    ]
    agent = agent_prev if isinstance(agent_prev, int) and 0 <= agent_prev < view.N else view.first_alive_agent(step)
    heads = (
        [{"label": "mean", "value": "mean"}]
        + [{"label": f"head {h}", "value": str(h)} for h in range(view.n_heads)]
        + [{"label": "all heads", "value": "all"}]
    )
    head = head_prev if head_prev in [h["value"] for h in heads] else "mean"
    return last, marks, step, agents, agent, heads, head, alerts


def slider_marks(last: int) -> dict:
    """Marks every 10 (or more) steps and at the last step, none closer than half a spacing."""
    if last <= 0:
        return {0: "0"}
    every = max(10, int(round(last / 6 / 10.0)) * 10)
    marks = {k: str(k) for k in range(0, last + 1, every) if last - k >= every / 2 or k == 0}
    marks[last] = str(last)
    return marks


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
        sub = (
            f" · fitted on {p.fitted_points:,}, the rest placed by transform"
            if 0 < p.fitted_points < p.n_points
            else ""
        )
        return [
            html.Div(className="bar done", children=html.Div(className="fill", style={"width": "100%"})),
            html.Span(f"{name} ready · {p.n_points:,} points · {how}{sub}", className="muted"),
        ]
    width = f"{100 * st.fraction:.0f}%" if st.fraction is not None else None
    fill = html.Div(className="fill", style={"width": width}) if width else html.Div(className="fill indeterminate")
    extra = ""
    if st.state == "stale" and st.projection is not None:
        extra = f" · showing the {METHODS.get(st.projection.method, st.projection.method)} fit meanwhile"
    left = f" · about {st.eta:.0f} s left" if st.eta is not None else ""
    return [
        html.Div(className="bar", children=fill),
        html.Span(f"{name}: {st.phase} · {st.elapsed:.1f} s{left}{extra}", className="progress-text"),
    ]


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
    elif coords.shape[0] > view.T:  # a live recording restarted its episode since the fit
        coords = coords[: view.T]
        note = "projection of an earlier version of this recording; refitting"
    wanted = (proj or {}).get("method")
    if wanted and wanted != p.method:
        note = (note + " · " if note else "") + f"{METHODS.get(wanted, wanted)} fitting; {METHODS.get(p.method)} shown"
    return view, coords, p, note


# ================================================================== step-dependent views
def step_views(service, root, step, proj, focus, colour, trail, agent, head, map_opts):
    """Everything that changes with the step, as the server draws it: role figure, map, entity
    attention bars, mixer bars, step label, step info. The page's layout carries these for its
    first step; later steps are drawn in the browser from episode_store / agent_store's tables
    (assets/step_view.js), to the same figures."""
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
    agent = agent if isinstance(agent, int) and 0 <= agent < view.N else view.first_alive_agent(s)
    head = guard.head_choice(head, view.n_heads)
    got = _projected(service, root, proj, focus)
    if isinstance(got, str):
        role = th.message_figure(got, title="Role evolution", error="failed" in got or "refused" in got)
    else:
        _, coords, p, note = got
        role = fg.role_figure(
            view,
            coords,
            s,
            colour or "cluster",
            int(trail or 0),
            extent=p.extent,
            highlight=agent,
            method=METHODS.get(p.method, p.method),
            note=note,
            explained=p.explained,
        )
    opts = map_opts or []
    att = fg.head_weights(view.ent_att[s, agent], view.ent_att_mean[s, agent], head if head != "all" else "mean")
    map_fig = fg.map_figure(
        view, s, attention=att if "attention" in opts else None, agent=agent, show_dead="dead" in opts
    )
    bars = fg.attention_bars(view, agent, head or "mean", s)
    mbars = fg.mixer_bars(view, agent, s)
    label = f"step {s} / {view.T - 1}"
    info = [sd.step_info(view, None if isinstance(got, str) else got[1], s)]
    if view.running:
        info.append(html.Span(" · live", className="live-inline"))
    return role, map_fig, bars, mbars, label, info


# the per-step tables of the last few (recording, projection, colouring, ...) choices: several
# tabs, or the page's own load, ask for the same one
_STEP_TABLES: OrderedDict = OrderedDict()
_STEP_TABLES_KEPT = 8


def _cached(key, build):
    if key in _STEP_TABLES:
        _STEP_TABLES.move_to_end(key)
        return _STEP_TABLES[key]
    out = build()
    _STEP_TABLES[key] = out
    while len(_STEP_TABLES) > _STEP_TABLES_KEPT:
        _STEP_TABLES.popitem(last=False)
    return out


def _focus_view(root, focus) -> tuple[RecordingView, str] | None:
    """The focus recording's view and its file's identity ("id|(mtime_ns, size)": both stores
    carry it as "recording", so the page never draws one recording's agent tables with another's
    episode), or None for no or an unreadable recording."""
    if not focus:
        return None
    try:
        path = resolve_id(root, focus)
        return load_view(path), f"{focus}|{file_stamp(path)}"
    except (TraceError, UnsafePath, OSError):
        return None


def episode_store(service, root, proj, focus, colour, trail, map_opts, version=None):
    """The focus recording's per-step tables of the role plot and the map (step_data.episode_data),
    from which assets/step_view.js draws every step without a server round trip. None (nothing to
    draw) for no or an unreadable recording: the page then keeps its message figures."""
    got_view = _focus_view(root, focus)
    if got_view is None:
        return None
    view, rec = got_view
    if view.T == 0:  # a live recording that has just started an episode: say so, not the old one
        return {"T": 0, "message": th.message_figure(NO_STEPS)}
    colour = colour if colour in fg.COLOUR_MODES else "cluster"
    trail = int(trail or 0)
    show_dead = "dead" in (map_opts or [])
    got = _projected(service, root, proj, focus)
    shown = (proj or {}).get("shown"), (proj or {}).get("method")
    key = f"{rec}|{shown}|{colour}|{trail}|{int(show_dead)}"

    def build():
        map_layout = fg.map_figure(view, 0)["layout"]
        if isinstance(got, str):
            msg = th.message_figure(got, title="Role evolution", error="failed" in got or "refused" in got)
            tables = sd.episode_data(view, None, None, msg, colour, trail, "", show_dead, map_layout, key)
        else:
            _, coords, p, note = got
            method = METHODS.get(p.method, p.method)
            role_layout = fg.role_figure(
                view, coords, 0, colour, 0, extent=p.extent, method=method, note=note, explained=p.explained
            )["layout"]
            tables = sd.episode_data(view, coords, role_layout, None, colour, trail, method, show_dead, map_layout, key)
        return {**tables, "recording": rec}

    return _cached(("episode", key), build)


def agent_store(root, focus, agent, head, map_opts, version=None):
    """The inspected agent's per-step attention lines and bar figures (step_data.agent_data)."""
    got_view = _focus_view(root, focus)
    if got_view is None or got_view[0].T == 0:
        return None
    view, rec = got_view
    agent = agent if isinstance(agent, int) and 0 <= agent < view.N else view.first_alive_agent(0)
    head = guard.head_choice(head, view.n_heads)
    lines = "attention" in (map_opts or [])
    key = f"{rec}|{agent}|{head}|{int(lines)}"
    return _cached(("agent", key), lambda: {**sd.agent_data(view, agent, head, lines, key), "recording": rec})


def episode_views(root, focus, agent, head, version, selection=None, trigger=None):
    """The whole-episode time plots of the focus recording: cluster timeline (with the selected
    agent-steps outlined), entity and mixer attention heatmaps of the inspected agent.

    trigger: the input that changed, when only one did. Then only what it alters is sent: an
    agent change leaves the timeline (the page marks its row, assets/step_marker.js), a heads
    change the timeline and the mixer heatmap, a selection change the heatmaps."""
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
    agent = agent if isinstance(agent, int) and 0 <= agent < view.N else view.first_alive_agent(0)
    head = guard.head_choice(head, view.n_heads)
    if trigger == "agent":  # the timeline's row names are relabelled in the browser (assets/step_marker.js)
        return no_update, fg.attention_heatmap(view, agent, head or "mean"), fg.mixer_heatmap(view, agent)
    if trigger == "head":
        return no_update, fg.attention_heatmap(view, agent, head or "mean"), no_update
    picked = [(t, i) for rid, t, i in parse_selected_points(selection) if rid == focus]
    timeline = fg.timeline_figure(view, selected=picked, agent=agent)
    if trigger == "selection":
        return timeline, no_update, no_update
    return timeline, fg.attention_heatmap(view, agent, head or "mean"), fg.mixer_heatmap(view, agent)


def map_legend(root, focus):
    """The map's legend (HTML, drawn once per recording)."""
    try:
        view = load_view(resolve_id(root, focus)) if focus else None
    except (TraceError, UnsafePath):
        return []
    if view is None:
        return []
    return [
        html.Span(className="legend-item", children=[html.Span(g, style={"color": c}, className="legend-glyph"), label])
        for g, c, label in fg.map_legend_items(view)
    ]


def figure3_view(service, root, proj, focus, colour):
    got = _projected(service, root, proj, focus)
    if isinstance(got, str):
        return th.message_figure(got, title="Figure 3", height=430)
    view, coords, p, _ = got
    return fg.figure3(
        view,
        coords,
        colour or "cluster",
        extent=p.extent,
        method=METHODS.get(p.method, p.method),
        explained=p.explained,
    )


def compare_view(service, root, proj, mode, alive_only):
    p = service.get((proj or {}).get("shown"))
    if p is None:
        return th.message_figure(
            "select two or more recordings (a source and an unseen task, or two checkpoints)",
            title="Cross-task comparison",
            height=560,
        )
    views, coords, index = [], [], []
    for r, (rid, c) in enumerate(zip(p.ids, p.coords)):
        try:
            v = load_view(resolve_id(root, rid))
        except (TraceError, UnsafePath):
            continue
        T = min(v.T, c.shape[0])  # a live recording may have grown past a stale projection
        if T > 0:
            views.append(v)
            coords.append(c[:T])
            index.append(r)
    if not views:
        return th.message_figure("no readable recording selected", height=560, error=True)
    caption = None
    if mode == "matched":  # clusters renumbered to roles matched across the recordings
        views, caption = roles_tab.with_matched_roles(views, METHODS.get(p.method, p.method))
        mode = "cluster"
    return fg.compare_figure(
        views,
        coords,
        mode or "task",
        METHODS.get(p.method, p.method),
        extent=p.extent,
        alive_only="alive" in (alive_only or []),
        caption=caption,
        explained=p.explained,
        rec_index=index,
    )


# ================================================================== play
def toggle_play(n_clicks):
    """Play/pause: an odd number of clicks plays; assets/page.js steps while the button says
    playing. The state follows from the click count alone: two clicks whose requests are in
    flight together (the second request leaves the first's answer unused) end paused."""
    playing = bool(n_clicks) and int(n_clicks) % 2 == 1
    return (not playing), ("❚❚ Pause" if playing else "▶ Play"), ("play-btn playing" if playing else "play-btn")


# ================================================================== linked views
def _click_agent(click, n_agents: int, kind: str):
    """The agent a click names, or None. role: customdata [step, agent]; map: unit index;
    timeline: agent index (and the step: x)."""
    pts = (click or {}).get("points") or []
    if not pts:
        return None, None
    pt = pts[0]
    cd = pt.get("customdata")
    if kind == "role":
        if isinstance(cd, list) and len(cd) >= 2:
            return int(cd[1]), None
        return None, None
    if kind == "timeline":
        if isinstance(cd, (int, float)):
            return int(cd), (int(pt["x"]) if isinstance(pt.get("x"), (int, float)) else None)
        return None, None
    if isinstance(cd, (int, float)) and 0 <= int(cd) < n_agents:  # map: allies are units 0..N-1
        return int(cd), None
    return None, None


def select_agent(root, focus, role_click, map_click, timeline_click, attn_click, agent_prev, trigger: str):
    """A click on an agent in any view selects it in all of them (and a timeline click moves the
    step there). Outputs: agent, step."""
    try:
        view = load_view(resolve_id(root, focus)) if focus else None
    except (TraceError, UnsafePath):
        return no_update, no_update
    if view is None:
        return no_update, no_update
    step = None
    if trigger == "role-graph":
        agent, _ = _click_agent(role_click, view.N, "role")
    elif trigger == "map-graph":
        agent, _ = _click_agent(map_click, view.N, "map")
    elif trigger == "timeline-graph":
        agent, step = _click_agent(timeline_click, view.N, "timeline")
    elif trigger == "attn-heat":  # an entity row of the inspected agent: select that unit if it is an agent
        pts = (attn_click or {}).get("points") or []
        name = pts[0].get("y") if pts else None
        a = agent_prev if isinstance(agent_prev, int) and 0 <= agent_prev < view.N else 0
        names = view.entity_names[a]
        unit = int(view.ent_unit[a, names.index(name)]) if name in names else -1
        agent = unit if 0 <= unit < view.N else None
    else:
        agent = None
    if agent is None or not 0 <= agent < view.N:
        return no_update, no_update
    return (agent if agent != agent_prev else no_update), (step if step is not None else no_update)


def update_selection(service, root, proj, focus, role_sel, compare_sel, trigger: str):
    """Box / lasso in the role plot (focus recording) or the cross-task plot (every recording of
    the projection) -> the selected agent-steps as [[recording id, step, agent], ...]."""
    sel = role_sel if trigger == "role-graph" else compare_sel
    pts = (sel or {}).get("points") or []
    out = []
    p = service.get((proj or {}).get("shown"))
    for pt in pts:
        cd = pt.get("customdata")
        if not isinstance(cd, list):
            continue
        if trigger == "role-graph" and len(cd) >= 2 and focus:
            out.append([focus, int(cd[0]), int(cd[1])])
        elif trigger == "compare-graph" and len(cd) >= 3 and p is not None and 0 <= int(cd[0]) < len(p.ids):
            out.append([p.ids[int(cd[0])], int(cd[1]), int(cd[2])])
    out = [list(x) for x in dict.fromkeys(tuple(x) for x in out)]
    return {"points": out, "source": trigger}


def selection_summary(root, selection):
    return describe_selection(root, selection)


def export_csv(service, root, n_clicks, selection, proj, focus):
    if not n_clicks:
        return no_update
    text, name = selection_csv(service, root, selection, proj, focus)
    if text is None:
        return no_update
    return {"content": text, "filename": name, "type": "text/csv"}


# ================================================================== app
def _single_trigger() -> str | None:
    """The id of the callback's one changed input, None when several changed (or on a first call)."""
    props = dash.ctx.triggered_prop_ids
    ids = {key.split(".")[0] for key in props}
    return ids.pop() if len(ids) == 1 else None


def register_callbacks(app: dash.Dash, root: Path, service: ProjectionService) -> None:
    def cb(*deps, **kw):
        return app.callback(*deps, **kw)

    for interval in ("poll", "progress-tick"):
        app.clientside_callback(
            ClientsideFunction(namespace="mcrr", function_name="paceTick"),
            Output(f"{interval}-ask", "data"),
            Input(interval, "n_intervals"),
            State(f"{interval}-answered", "data"),
            State(interval, "id"),
            prevent_initial_call=True,
        )
    cb(
        Output("rec-list", "children"),
        Output("listing-sig", "data"),
        Output("alerts", "children"),
        Output("rec-summary", "children"),
        Output("live-badge", "children"),
        Output("selected", "data"),
        Output("poll-answered", "data"),
        Input("poll-ask", "data"),
        State("selected", "data"),
        State("listing-sig", "data"),
    )(lambda n, sel, sig: (*refresh_recordings(root, n, sel, sig), n))

    def on_row_click(n_clicks, selected):
        trig = dash.ctx.triggered_id
        if not isinstance(trig, dict) or not any(n_clicks or []):
            return no_update  # rows (re)drawn, not clicked
        hit = [n for i, n in zip(dash.ctx.inputs_list[0], n_clicks) if i["id"] == trig]
        if not hit or not hit[0]:
            return no_update
        return toggle_recording(root, trig.get("rid"), selected)

    cb(
        Output("selected", "data", allow_duplicate=True),
        Input({"type": ROW, "rid": ALL}, "n_clicks"),
        State("selected", "data"),
        prevent_initial_call=True,
    )(on_row_click)
    cb(
        Output({"type": ROW, "rid": ALL}, "className"),
        Input("selected", "data"),
        State({"type": ROW, "rid": ALL}, "id"),
    )(mark_rows)
    cb(
        Output("version", "data"),
        Input("selected", "data"),
        Input("listing-sig", "data"),
        State("version", "data"),
        prevent_initial_call=True,
    )(lambda sel, sig, prev: selection_version(root, sel, sig, prev))
    cb(
        Output("focus", "options"),
        Output("focus", "value"),
        Input("version", "data"),
        State("focus", "value"),
        prevent_initial_call=True,
    )(lambda v, f: focus_options(root, v, f))

    def on_focus_meta(focus, version, step, follow, agent, head):
        # the step is set only when it has to move (clamped to a shorter recording, or following a
        # live one), and not as a declared output: Dash holds every callback whose input a pending
        # callback may change, and the step view (drawStep) must not wait for a live trace's
        # re-read to draw a step the user asked for
        last, marks, new_step, *rest = focus_meta(root, focus, version, step, follow, agent, head)
        if new_step != step:
            dash.set_props("step", {"value": new_step})
        return (last, marks, *rest)

    cb(
        Output("step", "max"),
        Output("step", "marks"),
        Output("agent", "options"),
        Output("agent", "value"),
        Output("head", "options"),
        Output("head", "value"),
        Output("focus-alerts", "children"),
        Input("focus", "value"),
        Input("version", "data"),
        State("step", "value"),
        State("follow", "value"),
        State("agent", "value"),
        State("head", "value"),
        prevent_initial_call=True,
    )(on_focus_meta)
    # linked views: a click on an agent anywhere selects it; box / lasso selects agent-steps
    cb(
        Output("agent", "value", allow_duplicate=True),
        Output("step", "value", allow_duplicate=True),
        Input("role-graph", "clickData"),
        Input("map-graph", "clickData"),
        Input("timeline-graph", "clickData"),
        Input("attn-heat", "clickData"),
        State("focus", "value"),
        State("agent", "value"),
        prevent_initial_call=True,
    )(lambda rc, mc, tc, ac, f, a: select_agent(root, f, rc, mc, tc, ac, a, dash.ctx.triggered_id))
    cb(
        Output("selection", "data"),
        Input("role-graph", "selectedData"),
        Input("compare-graph", "selectedData"),
        State("proj", "data"),
        State("focus", "value"),
        prevent_initial_call=True,
    )(lambda rs, cs, p, f: update_selection(service, root, p, f, rs, cs, dash.ctx.triggered_id))
    cb(
        Output("selection-list", "children"),
        Output("compare-selection-list", "children"),
        Input("selection", "data"),
        prevent_initial_call=True,
    )(lambda sel: (selection_summary(root, sel),) * 2)
    cb(
        Output("download-csv", "data"),
        Input("export-csv", "n_clicks"),
        State("selection", "data"),
        State("proj", "data"),
        State("focus", "value"),
        prevent_initial_call=True,
    )(lambda n, sel, p, f: export_csv(service, root, n, sel, p, f))
    app.clientside_callback(
        ClientsideFunction(namespace="mcrr", function_name="syncUrl"),
        Output("url-sink", "data"),
        Input("selected", "data"),
        Input("focus", "value"),
        Input("step", "value"),
        Input("method", "value"),
        Input("colour", "value"),
        Input("agent", "value"),
        Input("head", "value"),
        Input("tabs", "value"),
        Input("trail", "value"),
        Input("compare-colour", "value"),
    )

    def on_projection(version, method, tick, prev):
        # the projection store is set, not declared as an output, for the same reason as the step
        # in on_focus_meta: a progress poll in flight must not hold the views fed by the store
        store, progress, tick_off = projection_status(service, root, version, method, tick, prev)
        if store is not no_update:
            dash.set_props("proj", {"data": store})
        return progress, tick_off, tick

    cb(
        Output("progress", "children"),
        Output("progress-tick", "disabled"),
        Output("progress-tick-answered", "data"),
        Input("version", "data"),
        Input("method", "value"),
        Input("progress-tick-ask", "data"),
        State("proj", "data"),
        prevent_initial_call=True,
    )(on_projection)
    # a step is drawn in the browser (assets/step_view.js) from the episode's per-step tables, which
    # the server sends when the recording, projection, colouring or inspected agent change (and
    # right after the page loads: the layout itself carries the first step's figures, so the
    # first plot does not wait for the tables); the bars below the fold are drawn only while on screen
    cb(
        Output("episode-data", "data"),
        Input("proj", "data"),
        Input("focus", "value"),
        Input("colour", "value"),
        Input("trail", "value"),
        Input("map-opts", "value"),
        Input("version", "data"),
    )(lambda *a: episode_store(service, root, *a))
    cb(
        Output("agent-data", "data"),
        Input("focus", "value"),
        Input("agent", "value"),
        Input("head", "value"),
        Input("map-opts", "value"),
        Input("version", "data"),
    )(lambda *a: agent_store(root, *a))
    app.clientside_callback(
        ClientsideFunction(namespace="mcrr", function_name="drawDeferred"),
        Output("deferred-sink", "data"),
        Input("deferred-figures", "data"),
    )
    # the tables reach the step view through State, with a set_props'd revision as the trigger:
    # as Inputs, a table being re-read (a live trace grows every few seconds) would hold every
    # step change until it arrived
    app.clientside_callback(
        ClientsideFunction(namespace="mcrr", function_name="tablesArrived"),
        Output("tables-sink", "data"),
        Input("episode-data", "data"),
        Input("agent-data", "data"),
        prevent_initial_call=True,
    )
    app.clientside_callback(
        ClientsideFunction(namespace="mcrr", function_name="drawStep"),
        Output("role-graph", "figure"),
        Output("map-graph", "figure"),
        Output("step-label", "children"),
        Output("step-info", "children"),
        Output("roles-step", "data"),
        Input("step", "value"),
        Input("tables-rev", "data"),
        State("episode-data", "data"),
        State("agent-data", "data"),
        State("tabs", "value"),
        State("roles-window", "value"),
        prevent_initial_call=True,
    )
    cb(
        Output("timeline-graph", "figure"),
        Output("attn-heat", "figure"),
        Output("mixer-heat", "figure"),
        Input("focus", "value"),
        Input("agent", "value"),
        Input("head", "value"),
        Input("version", "data"),
        Input("selection", "data"),
        prevent_initial_call=True,
    )(lambda *a: episode_views(root, *a, trigger=_single_trigger()))
    cb(Output("map-legend", "children"), Input("focus", "value"), prevent_initial_call=True)(
        lambda f: map_legend(root, f)
    )
    cb(Output("fig3-graph", "figure"), Input("proj", "data"), Input("focus", "value"), Input("colour", "value"))(
        lambda *a: figure3_view(service, root, *a)
    )
    cb(
        Output("compare-graph", "figure"),
        Input("proj", "data"),
        Input("compare-colour", "value"),
        Input("compare-alive", "value"),
    )(lambda *a: compare_view(service, root, *a))
    cb(
        Output("paused", "data"),
        Output("play", "children"),
        Output("play", "className"),
        Input("play", "n_clicks"),
        prevent_initial_call=True,
    )(toggle_play)


PLOTLY_ROUTE = "/_mcrr/plotly.js"


def _use_plotly_bundle(app: dash.Dash, path: Path) -> None:
    """Serve `path` (a plotly.js bundle, e.g. the 1.5 MB cartesian partial bundle of plotly.js
    with scatter, bar and heatmap, all this dashboard draws) instead of Dash's full 4.8 MB one:
    the browser parses a third of the script before the first plot. dcc.Graph uses
    `window.Plotly` when a script has defined it, so Dash's own bundle is dropped from the page."""
    from dash import dcc as _dcc

    _dcc._js_dist[:] = [d for d in _dcc._js_dist if d.get("namespace") != "plotly"]
    data = path.read_bytes()
    app.server.add_url_rule(
        PLOTLY_ROUTE,
        "mcrr_plotly_js",
        lambda: flask.Response(
            data, mimetype="application/javascript", headers={"Cache-Control": "public, max-age=86400"}
        ),
    )


def plotly_bundle_path(plotly_js=None) -> Path | None:
    """The plotly.js bundle to serve: the argument, else $MCRR_PLOTLY_JS, else the partial bundle
    fetched into the virtualenv (viz_app.plotly_bundle) when it is there; "dash" (or none
    fetched) is Dash's full bundle (None)."""
    value = plotly_js or os.environ.get("MCRR_PLOTLY_JS")
    if value == "dash":
        return None
    if not value:
        from ..plotly_bundle import installed_bundle

        return installed_bundle()
    path = Path(value).expanduser()
    if not path.is_file():
        raise SystemExit(
            f"mcrr dashboard: plotly.js bundle {path} not found (MCRR_PLOTLY_JS / --plotly-js "
            "expected a .js file, e.g. plotly-cartesian.min.js from `npm pack plotly.js-cartesian-dist-min`)"
        )
    return path


def create_app(
    recordings_root, service: ProjectionService | None = None, host: str = "127.0.0.1", allow_hosts=(), plotly_js=None
) -> dash.Dash:
    """The Dash app serving the traces under `recordings_root` (and nothing else), answering
    requests whose Host names `host` (the address it is bound to) or one of allow_hosts;
    requests pass server_guard's checks."""
    root = Path(recordings_root).expanduser().resolve()
    bundle = plotly_bundle_path(plotly_js)
    app = dash.Dash(
        __name__,
        assets_folder=str(ASSETS),
        title="mcrr · role studio",
        update_title=None,
        suppress_callback_exceptions=False,
        external_scripts=[PLOTLY_ROUTE] if bundle else [],
    )
    if bundle:
        _use_plotly_bundle(app, bundle)
    service = service or ProjectionService()
    app._mcrr_service = service
    app._mcrr_root = root
    app.layout = lambda: build_layout(root, _page_query(), service)
    register_callbacks(app, root, app._mcrr_service)
    roles_tab.register(app, root, app._mcrr_service)
    guard.install_request_guard(app, bind_host=host, extra_hosts=allow_hosts)
    return app


def run_dashboard(
    recordings: str, host: str = "127.0.0.1", port: int = 8050, debug: bool = False, allow_hosts=(), plotly_js=None
) -> None:
    """Serve the dashboard (127.0.0.1 unless a host is given) until interrupted or sent SIGTERM."""
    root = Path(recordings).expanduser()
    if not root.is_dir():
        raise SystemExit(
            f"mcrr dashboard: recordings folder {root} does not exist "
            f"(make one with `mcrr replay CKPT --task T --out {root}`)"
        )
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise SystemExit(f"mcrr dashboard: port {port!r} is not a TCP port (1-65535)")
    try:
        host = guard.bind_address(host)
    except argparse.ArgumentTypeError as e:
        raise SystemExit(f"mcrr dashboard: host {host!r}: {e}") from None
    guard.warn_if_exposed(host, root.resolve())
    app = create_app(root, host=host, allow_hosts=allow_hosts, plotly_js=plotly_js)
    guard.install_stop_handlers("mcrr dashboard")
    print(f"mcrr dashboard: serving {root.resolve()} at http://{host}:{port}/  (Ctrl+C to stop)", flush=True)
    app.run(host=host, port=int(port), debug=bool(debug), use_reloader=False)


if __name__ == "__main__":  # python -m viz_app.dashboard.app RECORDINGS
    import sys

    run_dashboard(sys.argv[1] if len(sys.argv) > 1 else "recordings")
