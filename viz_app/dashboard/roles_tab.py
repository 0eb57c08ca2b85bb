"""The Roles tab: what each role cluster of the focus recording does, for a chosen window.

A card per cluster (name, share, action and target bars, health, distances, front share,
dwell), the cluster-to-cluster transition matrix, and for an unseen task its transfer weights
over the source tasks (the checkpoint's task representations, from the trace header). The
numbers come from `mcrr_core.roles` (docs/roles.md); this module only draws them.

The tab can re-cluster the recording on the other vector (z or e) without a new replay: the
per-step k-means of the replay (`role_clusters.cluster_trace`) is re-run on the saved trace,
and cached per (file, mtime, space). The silhouette of the shown labels is reported in the
clustered space and in the 2-D plane of the dashboard's current projection.

Registered on the app by `register(app, root, service)`; `roles_view` is a plain function
that tests call directly.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np
from dash import Input, Output, State, dcc, html, no_update

from mcrr_core.replay.trace import TraceError, load_trace
from mcrr_core.roles import match_recordings, profile_recording, transfer_weights
from mcrr_core.roles.space import SPACE_SYMBOL, caption, cluster_on_of, mean_silhouette, shown_space
from mcrr_core.roles.table import ACTION_SHORT

from . import theme as th
from .data import UnsafePath, file_stamp, relabelled, resolve_id

WINDOW_OPTIONS = {
    "all": "whole episode",
    "early": "early third",
    "middle": "middle third",
    "late": "late third",
    "step": "W steps around the step",
}
SPACE_OPTIONS = {"recorded": "as recorded", "role": "z (role)", "embedding": "e (embedding)"}
ACTION_COLOUR = {"attack": "#ff6b6b", "heal": th.HEAL, "move": "#4cc9f0", "stop": "#8b949e", "no_op": "#4a5361"}
METHOD_NAMES = {"pca": "PCA", "tsne": "t-SNE", "umap": "UMAP"}


def cluster_caption(header: dict, projection: str, shown: str) -> str:
    """What colours and what positions a view: 'colour: k-means k=3 on z, per step; position: PCA of z'."""
    return caption(cluster_on_of(header), int(header.get("n_clusters") or 0), projection, shown)


# ------------------------------------------------------------------ caches (per file version)
class _LRU:
    def __init__(self, size: int):
        self.size, self.items, self.lock = size, OrderedDict(), threading.Lock()

    def get(self, key, make):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        value = make()
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return value


_TRACES = _LRU(8)
_LABELS = _LRU(16)
_PROFILES = _LRU(64)
_PLANE = _LRU(64)


def trace_of(path: Path):
    return _TRACES.get((str(path), file_stamp(path)), lambda: load_trace(path))


def labels_of(path: Path, space: str):
    """(labels [T, N], silhouette per step [T] in the clustered space, clustered space) of a trace:
    its cluster_step and cluster_quality, or both re-made on `space`."""
    tr = trace_of(path)
    recorded = cluster_on_of(tr.header)
    if space in (None, "recorded", recorded):
        return tr.arrays["cluster_step"], tr.arrays["cluster_quality"], recorded

    def make():
        from mcrr_core.replay.role_clusters import cluster_trace

        return cluster_trace(
            tr.arrays, space, int(tr.header.get("n_clusters") or 3), seed=int(tr.header.get("seed") or 0)
        )

    labels, quality = _LABELS.get((str(path), file_stamp(path), space), make)
    return labels, quality, space


def profiles_of(path: Path, space: str, window):
    tr = trace_of(path)
    labels, _, on = labels_of(path, space)

    def make():
        rr = profile_recording(tr, window=window, labels=labels)
        rr.cluster_on = on
        return rr

    key = (str(path), file_stamp(path), on, window if isinstance(window, str) else tuple(window))
    return _PROFILES.get(key, make)


def step_window(T: int, step: int, width: int) -> tuple[int, int]:
    """W steps centred on the step, shifted to stay inside [0, T)."""
    width = max(1, min(int(width or 1), max(T, 1)))
    start = min(max(int(step or 0) - width // 2, 0), max(T - width, 0))
    return start, start + width


# ------------------------------------------------------------------ layout
def roles_layout() -> html.Div:
    controls = html.Div(
        className="inspector-controls roles-controls",
        children=[
            html.Span("window", className="muted"),
            dcc.Dropdown(
                id="roles-window",
                value="all",
                clearable=False,
                className="dropdown roles-dd",
                options=[{"label": v, "value": k} for k, v in WINDOW_OPTIONS.items()],
            ),
            html.Span("W", className="muted"),
            dcc.Input(id="roles-width", type="number", min=2, step=1, value=20, debounce=True, className="roles-width"),
            html.Span("cluster on", className="muted"),
            dcc.RadioItems(
                id="roles-space",
                value="recorded",
                inline=True,
                className="pills",
                options=[{"label": v, "value": k} for k, v in SPACE_OPTIONS.items()],
            ),
        ],
    )
    return html.Div(
        className="tab-body",
        children=[
            html.Div(
                className="card",
                children=[
                    html.Div(className="card-title", children=[html.Span("Roles of the focus recording"), controls]),
                    html.Div(id="roles-caption", className="muted note roles-caption"),
                    html.Div(id="roles-cards", className="role-cards"),
                    dcc.Store(id="roles-step"),  # the step, while this tab shows a window around it
                ],
            ),
            html.Div(
                className="grid-2",
                children=[
                    html.Div(
                        className="card",
                        children=[
                            dcc.Graph(
                                id="roles-transitions",
                                config=th.GRAPH_CONFIG,
                                className="graph",
                                style={"height": "360px"},
                                figure=th.message_figure("select a recording", height=360),
                            )
                        ],
                    ),
                    html.Div(className="card", children=[html.Div(id="roles-transfer")]),
                ],
            ),
        ],
    )


# ------------------------------------------------------------------ pieces
def _pct(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{100 * v:.0f}%"


def _num(v, d=1) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def _bar(label: str, value: float, colour: str, title: str = "") -> html.Div:
    w = 0.0 if not np.isfinite(value) else max(0.0, min(1.0, float(value)))
    return html.Div(
        className="rbar",
        title=title or f"{label}: {w:.3f}",
        children=[
            html.Span(label, className="rbar-label"),
            html.Div(
                className="rbar-track",
                children=html.Div(className="rbar-fill", style={"width": f"{100 * w:.1f}%", "background": colour}),
            ),
            html.Span(_pct(w), className="rbar-value"),
        ],
    )


def action_bars(p) -> list:
    a = p.actions
    moves = {k: a[k] for k in ("move_north", "move_south", "move_east", "move_west")}
    move_title = "move: " + ", ".join(f"{ACTION_SHORT[k]} {v:.2f}" for k, v in moves.items())
    rows = [
        ("attack", a["attack"], ""),
        ("heal", a["heal"], ""),
        ("move", sum(moves.values()), move_title),
        ("stop", a["stop"], ""),
        ("no_op", a["no_op"], ""),
    ]
    return [_bar(k.replace("_", "-"), v, ACTION_COLOUR[k], t) for k, v, t in rows if v > 0 or k in ("attack", "move")]


def target_bars(p) -> list:
    out = [_bar(f"→ {k}", v, "#ff9f9f") for k, v in list(p.targets.items())[:4]]
    out += [_bar(f"+ {k}", v, th.HEAL) for k, v in list(p.heal_targets.items())[:3]]
    return out or [html.Div("no attacks or heals", className="muted small")]


def _stat(label: str, value: str, title: str) -> html.Div:
    return html.Div(
        className="rstat",
        title=title,
        children=[html.Span(value, className="rstat-value"), html.Span(label, className="rstat-label")],
    )


def role_card(p, colour: str) -> html.Div:
    types = ", ".join(f"{k} {v:.0%}" for k, v in p.unit_types.items()) or "—"
    unused = p.share <= 0
    return html.Div(
        className="role-card" + (" unused" if unused else ""),
        style={"borderTopColor": colour},
        children=[
            html.Div(
                className="role-head",
                children=[
                    html.Span(className="swatch", style={"background": colour}),
                    html.Span(f"role {p.cluster}", className="role-id"),
                    html.Span(p.name, className="role-name"),
                    html.Span(_pct(p.share), className="role-share", title=f"{p.n_agent_steps} living agent-steps"),
                ],
            ),
            html.Div(types, className="muted small role-types"),
            html.Div(
                className="role-cols",
                children=[
                    html.Div(
                        className="role-col", children=[html.Div("actions", className="role-sub")] + action_bars(p)
                    ),
                    html.Div(
                        className="role-col", children=[html.Div("targets", className="role-sub")] + target_bars(p)
                    ),
                ],
            ),
            html.Div(
                className="rstats",
                children=[
                    _stat("health", _pct(p.hp), "mean (health + shield) fraction"),
                    _stat("focus fire", _pct(p.focus_fire), "share of attack steps on the team's most-attacked target"),
                    _stat(
                        "front",
                        _pct(p.front_share),
                        "share of steps closer to the enemy centroid than the team's median agent",
                    ),
                    _stat("retreat", _pct(p.retreat), "share of move steps away from the nearest enemy"),
                    _stat("d enemy", _num(p.dist_enemy), "mean distance to the nearest living enemy"),
                    _stat("d team", _num(p.dist_centroid), "mean distance to the team centroid"),
                    _stat("dwell", _num(p.dwell_steps), "mean steps before an agent leaves the cluster"),
                    _stat(
                        "Q",
                        _num(p.q_chosen, 2),
                        f"mean Q of the chosen action; margin over the mean legal Q {_num(p.q_margin, 2)}",
                    ),
                ],
            ),
        ],
    )


def wrap_label(text: str, width: int) -> str:
    """text broken at spaces into lines of at most `width` characters (a word longer stays whole),
    joined by <br> for a Plotly tick label."""
    lines: list[str] = []
    for word in text.split():
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return "<br>".join(lines)


def transition_figure(rr, height: int = 360) -> dict:
    """The transition matrix, its tick labels the cluster id and its name wrapped into short lines
    (the columns are narrow); the hover names both clusters in full."""
    k = rr.k
    full = [f"{c} {rr.clusters[c].name}" for c in range(k)]
    z = np.asarray(rr.transitions, float)
    text = [[f"{z[a, b]:.2f}" for b in range(k)] for a in range(k)]
    hover = [
        [
            f"from {full[a]}<br>to {full[b]}<br>share {z[a, b]:.3f} ({int(rr.transition_counts[a, b])} agent-steps)"
            for b in range(k)
        ]
        for a in range(k)
    ]
    ids = list(range(k))
    data = [
        {
            "type": "heatmap",
            "z": z,
            "x": ids,
            "y": ids,
            "zmin": 0,
            "zmax": 1,
            "text": text,
            "texttemplate": "%{text}",
            "hovertext": hover,
            "hoverinfo": "text",
            "showscale": False,
            "colorscale": [[0, th.PANEL], [1, th.ACCENT]],
            "textfont": {"color": th.TEXT},
        }
    ]
    lay = th.layout(
        "Role transitions · row: role at t, column: role at t+1",
        height=height,
        xaxis=th.axis(
            side="bottom",
            tickangle=0,
            title={"text": "to"},
            tickmode="array",
            tickvals=ids,
            ticktext=[wrap_label(t, max(8, 60 // max(k, 1))) for t in full],
            tickfont={"size": 11},
        ),
        yaxis=th.axis(
            autorange="reversed",
            title={"text": "from"},
            tickmode="array",
            tickvals=ids,
            ticktext=[wrap_label(t, 22) for t in full],
            tickfont={"size": 11},
        ),
        margin={"l": 170, "r": 16, "t": 40, "b": 92},
    )
    return {"data": data, "layout": lay}


def transfer_panel(header: dict) -> list:
    w = transfer_weights(header)
    task = header.get("task", "?")
    if not w:
        return [
            html.Div("Transfer weights", className="card-title"),
            html.Div(
                f"{task} is a source task of {header.get('checkpoint')}: it has its own task representation, "
                "no transfer weights."
                if header.get("task_kind") == "source"
                else f"the trace of {task} records no transfer weights",
                className="muted note",
            ),
        ]
    top = max(abs(v) for v in w.values()) or 1.0
    bars = [
        _bar(k, abs(v) / top, th.TASKS[i % len(th.TASKS)], title=f"{k}: weight {v:.3f}")
        for i, (k, v) in enumerate(sorted(w.items(), key=lambda kv: -abs(kv[1])))
    ]
    for b, (_k, v) in zip(bars, sorted(w.items(), key=lambda kv: -abs(kv[1]))):
        b.children[-1].children = f"{v:.2f}"
    return [
        html.Div(f"Transfer weights of the unseen task {task}", className="card-title"),
        html.Div(
            "its task representation as a combination of the source tasks' (MATTAR transfer, fitted with "
            "the explainer frozen); bar length relative to the largest |weight|",
            className="muted note",
        ),
        *bars,
    ]


# ------------------------------------------------------------------ the callback
def roles_view(root, focus, window, width, step, space, proj=None, service=None):
    """Outputs: caption children, cards, transition figure, transfer panel."""
    if not focus:
        msg = th.message_figure("select a recording", height=360)
        return "select a recording", [], msg, []
    try:
        path = resolve_id(root, focus)
        tr = trace_of(path)
    except (TraceError, UnsafePath, OSError) as e:
        msg = th.message_figure(str(e), height=360, error=True)
        return str(e), [], msg, []
    T = tr.n_steps
    win = step_window(T, step, width) if window == "step" else (window or "all")
    try:
        rr = profiles_of(path, space or "recorded", win)
        labels, quality, on = labels_of(path, space or "recorded")
    except ValueError as e:  # e.g. z asked of a checkpoint without a role encoder
        msg = th.message_figure(str(e), height=360, error=True)
        return str(e), [], msg, transfer_panel(tr.header)
    a, b = rr.window
    shown = shown_space(tr.arrays)
    q = np.asarray(quality[a:b], float)
    sil = float(np.nanmean(q)) if np.isfinite(q).any() else float("nan")  # the same as mean_silhouette there
    method, sil_plane = "PCA", None
    if service is not None and proj:
        p = service.get(proj.get("shown"))
        coords = p.for_id(focus) if p is not None else None
        if coords is not None and coords.shape[0] >= b:
            method = METHOD_NAMES.get(p.method, p.method)
            sil_plane = _PLANE.get(
                (str(path), file_stamp(path), on, proj.get("shown"), (a, b)),
                lambda: mean_silhouette(coords[a:b], labels[a:b]),
            )
    sym = SPACE_SYMBOL.get(on, on)
    cap = [
        html.Span(cluster_caption(dict(tr.header, cluster_on=on), method, shown)),
        html.Span(
            f" · window {rr.window_name + ', ' if not rr.window_name.startswith('steps') else ''}"
            f"steps {a}–{max(a, b - 1)} of {T}"
        ),
        html.Span(
            f" · mean silhouette {_num(sil, 2)} in {sym}"
            + (f", {_num(sil_plane, 2)} in the {method} plane" if sil_plane is not None else "")
        ),
    ]
    cards = [role_card(p, th.CLUSTER[p.cluster % len(th.CLUSTER)]) for p in rr.clusters]
    return cap, cards, transition_figure(rr), transfer_panel(tr.header)


def register(app, root: Path, service) -> None:
    def cb(*deps, **kw):
        return app.callback(*deps, **kw)

    def update(focus, window, width, step, space, tab, version, proj):
        import dash

        trig = dash.ctx.triggered_id
        if tab != "roles" or (trig == "roles-step" and window != "step"):
            return no_update, no_update, no_update, no_update
        return roles_view(root, focus, window, width, step, space, proj, service)

    cb(
        Output("roles-caption", "children"),
        Output("roles-cards", "children"),
        Output("roles-transitions", "figure"),
        Output("roles-transfer", "children"),
        Input("focus", "value"),
        Input("roles-window", "value"),
        Input("roles-width", "value"),
        Input("roles-step", "data"),
        Input("roles-space", "value"),
        Input("tabs", "value"),
        Input("version", "data"),
        Input("proj", "data"),
        State("step", "value"),
    )(lambda f, w, wd, _gated, sp, tab, v, p, step: update(f, w, wd, step, sp, tab, v, p))
    # "roles-step": the step, which the page's step view (app.py, assets/step_view.js) passes on
    # only while this tab shows a window around it; elsewhere steps are drawn in the browser alone


# ------------------------------------------------------------------ matched roles for the cross-task view
def with_matched_roles(views: list, projection: str = "PCA") -> tuple[list, str]:
    """Copies of RecordingViews whose `cluster` holds global role ids matched across them
    (mcrr_core.roles.match_recordings), and the caption saying how they were matched."""
    traces = []
    for v in views:
        try:
            traces.append(trace_of(Path(v.path)))
        except (TraceError, OSError):
            return views, "matched roles unavailable: a recording cannot be read"
    m = match_recordings(traces)
    out = []
    for j, v in enumerate(views):
        glob = m.relabel(j, v.cluster)
        k = max(int(glob.max(initial=-1)) + 1, v.n_clusters)
        # a global role keeps the name of the local cluster it matches in this recording
        local = m.relabel(j, np.arange(len(v.role_names)))
        names = [f"role {g}" for g in range(k)]
        for c, g in enumerate(local):
            if 0 <= g < k:
                names[g] = v.role_names[c]
        out.append(relabelled(v, glob, k, names))
    how = {
        "centroid": f"centroid distance in {SPACE_SYMBOL.get(m.roles[0].cluster_on, m.roles[0].cluster_on)}",
        "profile": "standardised behaviour profiles (different checkpoints)",
        "mixed": "centroids within its checkpoint, standardised behaviour profiles across checkpoints",
    }[m.method]
    shown = SPACE_SYMBOL.get(views[0].points_kind, views[0].points_kind) if views else "z"
    return out, (f"colour: roles matched to {m.recordings[0]} (Hungarian, {how}); position: {projection} of {shown}")


def step_plane_silhouette(coords: np.ndarray, cluster: np.ndarray, step: int) -> float | None:
    """Silhouette of the step's labels in the shown 2-D plane (coords [T, N, 2]); None when the
    projection does not cover the step."""
    from mcrr_core.roles.space import silhouette

    if step >= coords.shape[0] or step >= cluster.shape[0]:
        return None
    m = cluster[step] >= 0
    return silhouette(coords[step, m].astype(np.float64), cluster[step, m]) if m.sum() > 2 else float("nan")
