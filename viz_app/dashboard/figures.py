"""Plotly figures of one recording (or several), built as plain dicts from a RecordingView.

Plain dicts (not graph_objects) keep a step change cheap: no validation, few traces, arrays
sliced from what `data.load_view` precomputed. The figures with a time axis (timeline,
attention heatmaps) do not depend on the step at all: the current-step line over them is an
HTML element placed by assets/step_marker.js, so a step change never redraws a heatmap.
"""

from __future__ import annotations

import re

import numpy as np

from . import figure3_labels as F3
from . import theme as th
from .data import RecordingView

COLOUR_MODES = {"cluster": "role cluster", "type": "unit type", "agent": "agent", "alive": "alive"}


# ------------------------------------------------------------------ colours of points
def categories(view: RecordingView, t: np.ndarray, i: np.ndarray, mode: str):
    """Category name and colour for each (step t, agent i) point, and the legend order."""
    t = np.asarray(t)
    i = np.asarray(i)
    if mode == "type":
        names = np.array(view.type_names[: view.N], dtype=object)[i]
        order = [n for n in th.UNIT_TYPE_COLOUR if n in set(names)] + sorted(set(names) - set(th.UNIT_TYPE_COLOUR))
        colours = {n: th.UNIT_TYPE_COLOUR.get(n, th.MUTED) for n in order}
    elif mode == "agent":
        labels = [view.agent_label(k) for k in range(view.N)]
        names = np.array(labels, dtype=object)[i]
        order = labels
        colours = {labels[k]: th.AGENTS[k % len(th.AGENTS)] for k in range(view.N)}
    elif mode == "alive":
        alive = view.agent_alive[t, i]
        names = np.where(alive, "alive", "dead").astype(object)
        order, colours = ["alive", "dead"], {"alive": "#06d6a0", "dead": th.DEAD}
    else:
        c = view.cluster[t, i]
        label = [view.role_label(k) for k in range(view.n_clusters)]  # "0 front-line focus fire"
        names = np.array([label[k] if k >= 0 else "dead" for k in np.ravel(c)], dtype=object).reshape(np.shape(c))
        order = label + ["dead"]
        colours = {label[k]: th.CLUSTER[k % len(th.CLUSTER)] for k in range(view.n_clusters)}
        colours["dead"] = th.DEAD
    return names, colours, order


def _short(text: str, n: int) -> str:
    """text cut to n characters with an ellipsis (a tick label; the full text is in the hover)."""
    return text if len(text) <= n else text[: n - 1].rstrip() + "…"


def add_caption(lay: dict, text: str) -> dict:
    """A small line under the title saying what colours and what positions the points."""
    if text:
        lay.setdefault("annotations", []).append(
            {
                "text": text,
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": 0,
                "y": 1.0,
                "xanchor": "left",
                "yanchor": "bottom",
                "font": {"color": th.MUTED, "size": 11},
                "name": "caption",
            }
        )
        lay["margin"] = dict(lay.get("margin") or {}, t=max(58, (lay.get("margin") or {}).get("t", 40)))
    return lay


def _caption(view: RecordingView, method: str, mode: str) -> str:
    return view.cluster_caption(method) if mode == "cluster" else ""


def _axis_range(extent, which):
    return [extent[0], extent[1]] if which == "x" else [extent[2], extent[3]]


def axis_titles(method: str, explained=()) -> tuple[str, str]:
    """Axis titles of a 2-D projection; PCA's say how much of the variance each axis explains."""
    if method == "PCA" and len(explained) >= 2:
        return f"PC1 · {100 * explained[0]:.0f}% of variance", f"PC2 · {100 * explained[1]:.0f}%"
    return f"{method} 1", f"{method} 2"


# ------------------------------------------------------------------ trace styles
# The look of the per-step traces of the role plot and the map: everything but their per-point
# arrays. The server's figures below and the page's step renderer (assets/step_view.js, fed by
# step_data.py) both build their traces from these, so a trace looks the same either way.
def merged(base: dict, extra: dict) -> dict:
    """`base` with `extra` laid over it, nested dicts (marker, line, textfont) merged key by key."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


ROLE_TRACES = {
    "trail_lines": {
        "type": "scatter",
        "mode": "lines",
        "line": {"color": "rgba(230,237,243,0.18)", "width": 1.2},
        "hoverinfo": "skip",
        "showlegend": False,
        "name": "trail",
    },
    "trail_points": {
        "type": "scatter",
        "mode": "markers",
        "marker": {"size": 5},
        "hoverinfo": "text",
        "showlegend": False,
        "name": "trail",
    },
    "current": {
        "type": "scatter",
        "mode": "markers+text",
        "textposition": "middle center",
        "textfont": {"size": 11, "color": "#0d1117"},
        "marker": {"line": {"width": 1, "color": "#0d1117"}},
        "hoverinfo": "text",
    },
    "selected": {
        "type": "scatter",
        "mode": "markers",
        "hoverinfo": "skip",
        "showlegend": False,
        "name": "selected",
        "marker": {"color": "rgba(0,0,0,0)", "line": {"width": 2, "color": th.ACCENT}},
    },
}
ROLE_TITLE = "Role evolution · {method} of {kind} · step {step}"
ROLE_TRAIL_OPACITY = (0.75, 0.6)  # a trail point k of K steps back: 0.75 - 0.6 * k / K
ROLE_DEAD_OPACITY = 0.45
ROLE_SELECTED_GROW = 10  # the ring around the inspected agent: its marker size + this


def role_marker_sizes(view: RecordingView) -> np.ndarray:
    """[N] marker size of each agent in the role plot (by unit type)."""
    return np.array([th.UNIT_TYPE_SIZE.get(view.type_names[i], 12) for i in range(view.N)]) + 5


# ------------------------------------------------------------------ role evolution
def role_figure(
    view: RecordingView,
    coords: np.ndarray,
    step: int,
    mode: str = "cluster",
    trail: int = 0,
    extent=None,
    highlight: int | None = None,
    method: str = "PCA",
    note: str = "",
    height: int = 470,
    explained=(),
) -> dict:
    """Agents' role embeddings at `step` in the fitted 2-D space, with trails of the last k steps.
    Every point carries customdata [step, agent] (clicks select the agent, box / lasso select
    agent-steps)."""
    covered = coords.shape[0]
    s = int(min(max(step, 0), covered - 1))
    N = view.N
    agents = np.arange(N)
    data = []
    if trail > 0 and s > 0:
        t0 = max(0, s - int(trail))
        seg = coords[t0 : s + 1]  # [k+1, N, 2]
        k1 = seg.shape[0]
        xs = np.full((N, k1 + 1), np.nan)
        ys = np.full((N, k1 + 1), np.nan)
        xs[:, :k1], ys[:, :k1] = seg[:, :, 0].T, seg[:, :, 1].T
        data.append(merged(ROLE_TRACES["trail_lines"], {"x": xs.ravel(), "y": ys.ravel()}))
        tt = np.repeat(np.arange(t0, s), N)
        ii = np.tile(agents, s - t0)
        names, colours, _ = categories(view, tt, ii, mode)
        age = (s - tt) / max(1, s - t0)
        hi, slope = ROLE_TRAIL_OPACITY
        data.append(
            merged(
                ROLE_TRACES["trail_points"],
                {
                    "x": coords[tt, ii, 0],
                    "y": coords[tt, ii, 1],
                    "marker": {"color": [colours[n] for n in names], "opacity": (hi - slope * age)},
                    "customdata": np.stack([tt, ii], axis=1),
                    "hovertext": view.hover[tt, ii],
                },
            )
        )
    tt = np.full(N, s)
    names, colours, order = categories(view, tt, agents, mode)
    sizes = role_marker_sizes(view)
    for cat in order:
        m = names == cat
        if not m.any():
            continue
        idx = agents[m]
        dead = ~view.agent_alive[s, idx]
        data.append(
            merged(
                ROLE_TRACES["current"],
                {
                    "name": cat,
                    "x": coords[s, idx, 0],
                    "y": coords[s, idx, 1],
                    "text": [str(k) for k in idx],
                    "customdata": np.stack([np.full(len(idx), s), idx], axis=1),
                    "marker": {
                        "size": sizes[idx],
                        "color": colours[cat],
                        "opacity": np.where(dead, ROLE_DEAD_OPACITY, 1.0),
                    },
                    "hovertext": view.hover[s, idx],
                },
            )
        )
    if highlight is not None and 0 <= highlight < N:
        data.append(
            merged(
                ROLE_TRACES["selected"],
                {
                    "x": [coords[s, highlight, 0]],
                    "y": [coords[s, highlight, 1]],
                    "marker": {"size": sizes[highlight] + ROLE_SELECTED_GROW},
                },
            )
        )
    extent = extent or (
        float(coords[..., 0].min()),
        float(coords[..., 0].max()),
        float(coords[..., 1].min()),
        float(coords[..., 1].max()),
    )
    title = ROLE_TITLE.format(method=method, kind=view.points_kind, step=s)
    xt, yt = axis_titles(method, explained)
    lay = th.layout(
        title,
        height=height,
        uirevision=f"role-{view.path}-{method}",
        dragmode="select",
        xaxis=th.axis(range=_axis_range(extent, "x"), showticklabels=False, title={"text": xt}),
        yaxis=th.axis(range=_axis_range(extent, "y"), showticklabels=False, title={"text": yt}),
        # the legend sits on the figure's bottom edge (container coordinates), below the x axis's
        # title in the bottom margin, however many categories it lists
        legend={
            "orientation": "h",
            "yref": "container",
            "y": 0.0,
            "x": 0,
            "yanchor": "bottom",
            "font": {"color": th.MUTED, "size": 11},
            "bgcolor": "rgba(0,0,0,0)",
        },
        margin={"l": 30, "r": 16, "t": 40, "b": 74},
    )
    add_caption(lay, _caption(view, method, mode))
    if note:
        lay.setdefault("annotations", []).append(
            {
                "text": note,
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": 1,
                "y": 1.0,
                "xanchor": "right",
                "yanchor": "bottom",
                "font": {"color": th.ACCENT, "size": 11},
            }
        )
    return {"data": data, "layout": lay}


def stage_steps(T: int, n_alive=None) -> list[tuple[str, int, int, int]]:
    """Figure 3's early / middle / late stages: (name, first step, last step, shown step).

    The late stage shows its last step at which as many agents live as at any step of that third
    (`n_alive` [T]), so panel (c) shows the team's roles, not mostly dead agents."""
    if T <= 0:
        return []
    b = [0, T // 3, (2 * T) // 3, T]
    out = []
    for k, name in enumerate(("early", "middle", "late")):
        lo, hi = b[k], max(b[k], b[k + 1] - 1)
        shown = {0: lo + (hi - lo) // 5, 1: (lo + hi) // 2, 2: hi}[k]
        if k == 2 and n_alive is not None:
            seg = np.asarray(n_alive)[lo : hi + 1]
            if len(seg):
                shown = lo + int(np.nonzero(seg == seg.max())[0][-1])
        out.append((name, lo, hi, min(shown, T - 1)))
    return out


FIG3_MARKER, FIG3_FONT = 7, 11  # px on screen; the publication export scales both (assets/page.js)


def _fig3_circles(view: RecordingView, coords: np.ndarray, shown: int, span: float) -> list[tuple]:
    """[(cluster, cx, cy, r)] dashed circles around the role clusters at the shown step; a
    spread-out cluster (r > 0.3 of the span) gets none: it would cover the panel and say nothing."""
    out = []
    for c in range(view.n_clusters):
        m = (view.cluster[shown] == c) & view.agent_alive[shown]
        if m.sum() < 2:
            continue
        pts = coords[shown, m]
        ctr = pts.mean(axis=0)
        r = float(np.linalg.norm(pts - ctr, axis=1).max()) * 1.15 + 0.02 * span
        if r <= 0.3 * span:
            out.append((c, float(ctr[0]), float(ctr[1]), r))
    return out


def figure3(
    view: RecordingView,
    coords: np.ndarray,
    mode: str = "cluster",
    extent=None,
    method: str = "t-SNE",
    height: int = 430,
    explained=(),
) -> dict:
    """The paper's Figure 3: role embeddings at the start, middle and end of the episode.

    Each panel shows the stage's points faintly and the agents' numbers at one step of it, with
    a dashed circle around each role cluster (as in the paper). The numbers sit beside their
    markers, agents on one spot share a label (figure3_labels.py); the panels' shared ranges
    hold every circle and label; the role legend lies in the bottom margin, under the axis
    titles, at screen and at publication size.
    """
    T = coords.shape[0]
    data, shapes, annotations = [], [], []
    extent = extent or (
        float(coords[..., 0].min()),
        float(coords[..., 0].max()),
        float(coords[..., 1].min()),
        float(coords[..., 1].max()),
    )
    gap = 0.03
    w = (1 - 2 * gap) / 3
    lay = th.layout(
        f"Role evolution in three stages · {method} · {view.label}",
        height=height,
        margin={"l": 30, "r": 16, "t": 66, "b": 58},
        # in the container's bottom margin, below the axis titles (which sit just under the panels)
        legend={
            "orientation": "h",
            "yref": "container",
            "y": 0.0,
            "yanchor": "bottom",
            "x": 0,
            "xanchor": "left",
            "font": {"color": th.MUTED, "size": 11},
            "itemwidth": 30,
            "tracegroupgap": 0,
        },
    )
    seen = set()
    agents = np.arange(view.N)
    span = min(extent[1] - extent[0], extent[3] - extent[2])
    stages = stage_steps(T, view.agent_alive[:T].sum(axis=1))
    circles = {shown: _fig3_circles(view, coords, shown, span) for _, _, _, shown in stages}
    xr, yr = F3.panel_ranges(extent, [c[1:] for cs in circles.values() for c in cs])
    xt, yt = axis_titles(method, explained)
    for k, (name, lo, hi, shown) in enumerate(stages):
        ax = "" if k == 0 else str(k + 1)
        lay[f"xaxis{ax}"] = th.axis(
            domain=[k * (w + gap), k * (w + gap) + w],
            range=xr,
            showticklabels=False,
            anchor=f"y{ax}",
            title={"text": xt, "standoff": 4, "font": {"size": 11}},
        )
        lay[f"yaxis{ax}"] = th.axis(
            range=yr,
            showticklabels=False,
            anchor=f"x{ax}",
            title={"text": yt if k == 0 else "", "standoff": 4, "font": {"size": 11}},
        )
        tt = np.repeat(np.arange(lo, hi + 1), view.N)
        ii = np.tile(agents, hi - lo + 1)
        names, colours, order = categories(view, tt, ii, mode)
        for cat in order:
            m = names == cat
            if m.any():
                data.append(
                    {
                        "type": "scatter",
                        "mode": "markers",
                        "xaxis": f"x{ax}",
                        "yaxis": f"y{ax}",
                        "x": coords[tt[m], ii[m], 0],
                        "y": coords[tt[m], ii[m], 1],
                        "name": cat,
                        "legendgroup": cat,
                        "showlegend": False,
                        "hovertext": view.hover[tt[m], ii[m]],
                        "hoverinfo": "text",
                        "marker": {"size": 3, "color": colours[cat], "opacity": 0.22},
                    }
                )
        sn, _, _ = categories(view, np.full(view.N, shown), agents, mode)
        living = view.agent_alive[shown]
        for cat in order:
            m = (sn == cat) & living  # dead agents keep only their faint points
            if not m.any():
                continue
            idx = agents[m]
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "xaxis": f"x{ax}",
                    "yaxis": f"y{ax}",
                    "x": coords[shown, idx, 0],
                    "y": coords[shown, idx, 1],
                    "name": cat,
                    "legendgroup": cat,
                    "showlegend": cat not in seen,
                    "customdata": np.stack([np.full(len(idx), shown), idx], axis=1),
                    "hovertext": view.hover[shown, idx],
                    "hoverinfo": "text",
                    "marker": {"size": FIG3_MARKER, "color": colours[cat], "line": {"width": 0.8, "color": "#0d1117"}},
                }
            )
            seen.add(cat)
        live = agents[living]
        uv = np.stack(
            [(coords[shown, live, 0] - xr[0]) / (xr[1] - xr[0]), (coords[shown, live, 1] - yr[0]) / (yr[1] - yr[0])],
            axis=1,
        )
        labels = F3.place_labels(uv, [str(i) for i in live], FIG3_FONT, FIG3_MARKER)
        if labels:
            groups = [live[g] for g, _, _, _ in labels]
            data.append(  # the numbers: one label per group of agents on one spot, beside the markers
                {
                    "type": "scatter",
                    "mode": "markers+text",
                    "xaxis": f"x{ax}",
                    "yaxis": f"y{ax}",
                    "x": [float(coords[shown, g, 0].mean()) for g in groups],
                    "y": [float(coords[shown, g, 1].mean()) for g in groups],
                    "text": [text for _, text, _, _ in labels],
                    "textposition": [pos for _, _, pos, _ in labels],
                    "textfont": {"size": FIG3_FONT},  # the layout's text colour: legible on dark and on white
                    "marker": {"size": FIG3_MARKER, "opacity": 0},
                    "name": "agent numbers",
                    "showlegend": False,
                    "hoverinfo": "skip",
                }
            )
        for c, cx, cy, r in circles[shown]:
            shapes.append(
                {
                    "type": "circle",
                    "xref": f"x{ax}",
                    "yref": f"y{ax}",
                    "x0": cx - r,
                    "x1": cx + r,
                    "y0": cy - r,
                    "y1": cy + r,
                    "layer": "below",
                    "line": {"dash": "dash", "width": 1.2, "color": th.CLUSTER[c % len(th.CLUSTER)]},
                }
            )
        annotations.append(
            {
                "text": f"({'abc'[k]}) {name} · steps {lo}–{hi} · numbers at step {shown}",
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": k * (w + gap),
                "y": 1.0,
                "yshift": 2,
                "xanchor": "left",
                "yanchor": "bottom",
                "font": {"size": 11, "color": th.MUTED},
            }
        )
    lay["shapes"] = shapes
    lay["annotations"] = annotations
    if mode == "cluster":  # above the panels' own titles
        lay["annotations"].append(
            {
                "text": view.cluster_caption(method),
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": 0,
                "y": 1.0,
                "yshift": 20,
                "xanchor": "left",
                "yanchor": "bottom",
                "font": {"color": th.MUTED, "size": 11},
                "name": "caption",
            }
        )
    return {"data": data, "layout": lay}


MAP_TITLE = "Map · step {step} · {allies} vs {enemies} alive"
MAP_TRACES = {
    "ally": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "name": "ally attacks",
        "line": {"color": "rgba(76,201,240,0.45)", "width": 1.3, "dash": "solid"},
    },
    "enemy": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "name": "enemy attacks",
        "line": {"color": "rgba(255,107,107,0.45)", "width": 1.3, "dash": "solid"},
    },
    "heal": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "name": "heals",
        "line": {"color": "rgba(63,185,80,0.7)", "width": 1.3, "dash": "dot"},
    },
    "attention": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "showlegend": False,
        "name": "attention",
        "line": {"color": "rgba(240,180,41,0.75)"},
    },
    "attention_marks": {
        "type": "scatter",
        "mode": "markers",
        "hoverinfo": "text",
        "marker": {"size": 6, "color": th.ACCENT, "symbol": "circle"},
    },
    "hp_bg": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "showlegend": False,
        "name": "hp",
        "line": {"color": th.HP_BG, "width": 3},
    },
    "hp": {
        "type": "scatter",
        "mode": "lines",
        "hoverinfo": "skip",
        "showlegend": False,
        "name": "hp",
        "line": {"color": th.HP_OK, "width": 3},
    },
    "agents": {
        "type": "scatter",
        "mode": "markers+text",
        "name": "agents",
        "textfont": {"size": 11, "color": "#0d1117"},
        "textposition": "middle center",
        "showlegend": False,
        "hoverinfo": "text",
    },
    "enemies": {
        "type": "scatter",
        "mode": "markers",
        "name": "enemies",
        "hoverinfo": "text",
        "showlegend": False,
        "marker": {"color": th.ENEMY, "line": {"width": 1.5, "color": th.ENEMY_EDGE}},
    },
    "enemy_numbers": {
        "type": "scatter",
        "mode": "markers+text",
        "name": "enemy numbers",
        "hoverinfo": "skip",
        "showlegend": False,
        "textfont": {"size": 9, "color": "#ffb4a8"},
        "marker": {"size": 14, "opacity": 0},
    },
}
MAP_ATTENTION_WIDTH = (1.0, 14.0)  # an attention line's width: 1 + 14 * weight
MAP_ATTENTION_MIN = 0.02  # weaker attention is not drawn
MAP_ATTENTION_TOP_K = 8  # at most this many attention lines
MAP_HP_BAR = (0.8, 1.0)  # a health bar: this far above the unit, this long at full health
MAP_AGENT_LINE = {"inspected": (2.5, th.ACCENT), "other": (1.0, "#0d1117")}  # outline (width, colour)
MAP_OPACITY = {"agent": (1.0, 0.35), "enemy": (0.9, 0.3)}  # (alive, dead)


def map_unit_style(view: RecordingView) -> tuple[list, list]:
    """[U] marker size and symbol of each unit on the map (by unit type)."""
    U = len(view.type_names)
    sizes = [th.UNIT_TYPE_SIZE.get(view.type_names[u], 12) + 6 for u in range(U)]
    symbols = [th.UNIT_TYPE_SYMBOL.get(view.type_names[u], "circle") for u in range(U)]
    return sizes, symbols


def map_agent_colour(view: RecordingView, tc: int, u: int) -> str:
    """An agent's colour on the map at step tc: its role cluster's, grey when dead or unclustered."""
    return th.CLUSTER[int(view.cluster[tc, u]) % len(th.CLUSTER)] if view.cluster[tc, u] >= 0 else th.DEAD


def map_hover(view: RecordingView, t: int, u: int) -> str:
    """The hover text of unit u on the map at step t."""
    tc = min(t, view.T - 1)
    alive, tgt, U, N = view.alive[t], view.target[t], view.alive.shape[1], view.N
    tgt_u = int(tgt[u])
    line = f"<br>→ {view.unit_labels[tgt_u]}" if alive[u] and 0 <= tgt_u < U else ""
    c = f"<br>{view.role_text(int(view.cluster[tc, u]))}" if u < N and view.cluster[tc, u] >= 0 else ""
    if u < N and alive[u] and t < view.T:  # an agent's action this step, its target and its Q
        line = f"<br>{view.action_text[t, u]}"
    state = f"hp {view.hp[t, u]:.0f}/{view.hp_max[u]:.0f}" if alive[u] else "dead"
    return f"<b>{view.unit_labels[u]}</b><br>{state}{c}{line}"


def map_enemy_numbers(view: RecordingView, pos: np.ndarray, enemy, ally) -> dict:
    """The inspector's "enemy 2 (marine)" number of each shown enemy, small, beside its marker;
    enemies on one spot share a label ("2,5"), clear of the other units (figure3_labels.place_labels).
    pos: [U, 2] positions at the step; enemy, ally: the shown units' indices. Returns the trace's
    x, y, text and textposition (the style is MAP_TRACES["enemy_numbers"])."""
    N = view.N
    x0, x1, y0, y1 = view.map_extent
    origin, scale = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
    px = scale * min(560 / scale[0], 410 / scale[1])  # the axes keep x : y = 1 : 1 in a ~560 x 410 px plot
    enemy, ally = np.asarray(enemy, dtype=int), np.asarray(ally, dtype=int)
    tags = F3.place_labels(
        (pos[enemy] - origin) / scale,
        [str(u - N) for u in enemy],
        9,
        14,
        merge=0.02,
        panel_px=px,
        others=(pos[ally] - origin) / scale,
        positions=F3.BESIDE_FIRST,
    )
    return {
        "x": [float(pos[enemy[g], 0].mean()) for g, _, _, _ in tags],
        "y": [float(pos[enemy[g], 1].mean()) for g, _, _, _ in tags],
        "text": [t for _, t, _, _ in tags],
        "textposition": [p for _, _, p, _ in tags],
    }


def map_attention(
    view: RecordingView, agent: int, t: int, attention: np.ndarray, top_k: int = MAP_ATTENTION_TOP_K
) -> list:
    """The entities `agent` attends to most at step t, drawn as lines: [(unit, weight, hover), ...]."""
    w = np.asarray(attention, dtype=float)
    order = [e for e in np.argsort(-w)[:top_k] if w[e] >= MAP_ATTENTION_MIN]
    return [
        (
            int(view.ent_unit[agent, e]),
            float(w[e]),
            f"{view.agent_label(agent)} → {view.entity_names[agent][e]}<br>attention {w[e]:.3f}",
        )
        for e in order
    ]


# ------------------------------------------------------------------ map
def map_figure(
    view: RecordingView,
    step: int,
    attention: np.ndarray | None = None,
    agent: int | None = None,
    show_dead: bool = False,
    height: int = 470,
    top_k: int = MAP_ATTENTION_TOP_K,
) -> dict:
    """Units at `step` (the state before the step's actions): role colours, type sizes, hp bars,
    attack/heal lines from unit_target, and optionally `agent`'s attention drawn as lines."""
    t = int(min(max(step, 0), view.pos.shape[0] - 1))
    tc = min(t, view.T - 1)
    pos, alive, N = view.pos[t], view.alive[t], view.N
    U = pos.shape[0]
    show = alive | show_dead
    data = []
    # attacks and heals (drawn under the units)
    tgt = view.target[t]
    segs = {"ally": ([], []), "enemy": ([], []), "heal": ([], [])}
    for u in np.nonzero(alive & (tgt >= 0) & (tgt < U))[0]:
        v = int(tgt[u])
        heal = (u < N) == (v < N)
        kind = "heal" if heal else ("ally" if u < N else "enemy")
        xs, ys = segs[kind]
        xs += [pos[u, 0], pos[v, 0], None]
        ys += [pos[u, 1], pos[v, 1], None]
    for kind in ("ally", "enemy", "heal"):
        xs, ys = segs[kind]
        if xs:
            data.append(merged(MAP_TRACES[kind], {"x": xs, "y": ys}))
    # the selected agent's attention, one line per strongly attended entity
    if attention is not None and agent is not None and 0 <= agent < N and alive[agent]:
        mx, my, mt = [], [], []
        w0, w1 = MAP_ATTENTION_WIDTH
        for v, w, text in map_attention(view, agent, t, attention, top_k):
            data.append(
                merged(
                    MAP_TRACES["attention"],
                    {"x": [pos[agent, 0], pos[v, 0]], "y": [pos[agent, 1], pos[v, 1]], "line": {"width": w0 + w1 * w}},
                )
            )
            mx.append((pos[agent, 0] + pos[v, 0]) / 2)
            my.append((pos[agent, 1] + pos[v, 1]) / 2)
            mt.append(text)
        if mx:
            data.append(
                merged(
                    MAP_TRACES["attention_marks"],
                    {"x": mx, "y": my, "hovertext": mt, "name": f"attention of {view.agent_label(agent)}"},
                )
            )
    # health bars
    idx = np.nonzero(show)[0]
    bx, by, fx, fy = [], [], [], []
    above, length = MAP_HP_BAR
    for u in idx:
        if not alive[u]:
            continue
        x, y = float(pos[u, 0]), float(pos[u, 1]) + above
        bx += [x - length / 2, x + length / 2, None]
        by += [y, y, None]
        fx += [x - length / 2, x - length / 2 + length * float(view.hp_frac[t, u]), None]
        fy += [y, y, None]
    if bx:
        data.append(merged(MAP_TRACES["hp_bg"], {"x": bx, "y": by}))
        data.append(merged(MAP_TRACES["hp"], {"x": fx, "y": fy}))

    # units
    sizes, symbols = map_unit_style(view)
    ally = idx[idx < N]
    if len(ally):
        lw = {k: MAP_AGENT_LINE["inspected" if k == agent else "other"] for k in ally}
        op = MAP_OPACITY["agent"]
        data.append(
            merged(
                MAP_TRACES["agents"],
                {
                    "x": pos[ally, 0],
                    "y": pos[ally, 1],
                    "text": [str(u) for u in ally],
                    "customdata": ally,
                    "hovertext": [map_hover(view, t, u) for u in ally],
                    "marker": {
                        "size": [sizes[u] for u in ally],
                        "symbol": [symbols[u] for u in ally],
                        "color": [map_agent_colour(view, tc, u) if alive[u] else th.DEAD for u in ally],
                        "opacity": [op[0] if alive[u] else op[1] for u in ally],
                        "line": {"width": [lw[u][0] for u in ally], "color": [lw[u][1] for u in ally]},
                    },
                },
            )
        )
    enemy = idx[idx >= N]
    if len(enemy):
        op = MAP_OPACITY["enemy"]
        data.append(
            merged(
                MAP_TRACES["enemies"],
                {
                    "x": pos[enemy, 0],
                    "y": pos[enemy, 1],
                    "hovertext": [map_hover(view, t, u) for u in enemy],
                    "customdata": enemy,
                    "marker": {
                        "size": [sizes[u] for u in enemy],
                        "symbol": [symbols[u] for u in enemy],
                        "opacity": [op[0] if alive[u] else op[1] for u in enemy],
                    },
                },
            )
        )
        data.append(merged(MAP_TRACES["enemy_numbers"], map_enemy_numbers(view, pos, enemy, ally)))
    ex = view.map_extent
    n_alive = int(alive[:N].sum()), int(alive[N:].sum())
    lay = th.layout(
        MAP_TITLE.format(step=t, allies=n_alive[0], enemies=n_alive[1]),
        height=height,
        uirevision=f"map-{view.path}",
        xaxis=th.axis(range=[ex[0], ex[1]], showticklabels=False, showgrid=False, zeroline=False),
        yaxis=th.axis(
            range=[ex[2], ex[3]], showticklabels=False, showgrid=False, zeroline=False, scaleanchor="x", scaleratio=1
        ),
        showlegend=False,
        margin={"l": 16, "r": 16, "t": 40, "b": 16},
        plot_bgcolor="#10151c",
    )
    return {"data": data, "layout": lay}


SHAPE_GLYPH = {"circle": "●", "square": "■", "diamond": "◆", "hexagon": "⬢", "triangle-up": "▲"}


def map_legend_items(view: RecordingView) -> list[tuple[str, str, str]]:
    """The map's legend as (glyph, colour, label): unit shapes, enemies, role colours, lines. The page
    draws it as HTML under the map: a Plotly legend is redrawn with every step."""
    out = [
        (SHAPE_GLYPH.get(th.UNIT_TYPE_SYMBOL[n], "●"), th.MUTED, n)
        for n in th.UNIT_TYPE_SYMBOL
        if n in set(view.type_names)
    ]
    out.append(("●", th.ENEMY_EDGE, "enemy (grey, red edge)"))
    out += [("●", th.CLUSTER[k % len(th.CLUSTER)], view.role_label(k)) for k in range(view.n_clusters)]
    out += [
        ("—", "#4cc9f0", "ally attacks"),
        ("—", th.ENEMY_EDGE, "enemy attacks"),
        ("┄", th.HEAL, "heals"),
        ("—", th.ACCENT, "attention of the inspected agent"),
    ]
    return out


# ------------------------------------------------------------------ cluster timeline
def timeline_row_names(view: RecordingView, agent: int | None) -> list[str]:
    """[N] the timeline's row names, the inspected agent's marked: all that an agent change
    alters in the timeline (the page relabels them itself, assets/step_marker.js)."""
    return [("▶ " if i == agent else "") + view.agent_label(i) for i in range(view.N)]


def timeline_figure(view: RecordingView, height: int = 330, selected=(), agent: int | None = None) -> dict:
    """Agents x steps heatmap of the per-step role cluster, and the cluster quality per step.

    `selected`: (step, agent) pairs picked by box / lasso in a projection, outlined; `agent`:
    the inspected agent, whose row label is marked. Cells carry customdata = agent index."""
    K = view.n_clusters
    z = view.cluster.T + 1.5  # [N, T]; band 0 = dead, band k+1 = role k
    n = K + 1
    scale = []
    for v in range(n):
        colour = th.DEAD if v == 0 else th.CLUSTER[(v - 1) % len(th.CLUSTER)]
        scale += [[v / n, colour], [(v + 1) / n, colour]]
    hover = np.array(
        [
            [
                f"{view.agent_label(i)}<br>step {t}<br>"
                + (
                    f"{view.role_text(int(view.cluster[t, i]))}<br>{view.action_text[t, i]}"
                    if view.cluster[t, i] >= 0
                    else "dead"
                )
                for t in range(view.T)
            ]
            for i in range(view.N)
        ],
        dtype=object,
    )
    finite = np.isfinite(view.quality)
    q = np.where(finite, view.quality, None)
    qlo = float(min(0.0, np.nanmin(view.quality))) if finite.any() else 0.0
    data = [
        {
            "type": "heatmap",
            "z": z,
            "x": np.arange(view.T),
            "y": np.arange(view.N),  # rows by agent index; their names are the y axis's tick texts
            "colorscale": scale,
            "zmin": 0,
            "zmax": n,
            "hovertext": hover,
            "hoverinfo": "text",
            "xgap": 0,
            "ygap": 1,
            "name": "clusters",
            "customdata": np.repeat(np.arange(view.N)[:, None], view.T, axis=1),
            "colorbar": {
                "tickvals": [v + 0.5 for v in range(n)],
                "ticktext": ["dead"] + [_short(view.role_label(k), 24) for k in range(K)],
                "len": 0.72,
                "y": 1,
                "yanchor": "top",
                "thickness": 12,
                "outlinewidth": 0,
                "tickfont": {"color": th.MUTED, "size": 11},
            },
        },
        {
            "type": "scatter",
            "mode": "lines",
            "x": np.arange(view.T),
            "y": q,
            "yaxis": "y2",
            "name": "silhouette",
            "line": {"color": th.ACCENT, "width": 1.6},
            "connectgaps": False,
            "hovertemplate": "step %{x}<br>silhouette %{y:.3f}<extra></extra>",
        },
    ]
    sel = [(int(t), int(i)) for t, i in selected if 0 <= int(t) < view.T and 0 <= int(i) < view.N]
    if sel:
        data.append(
            {
                "type": "scatter",
                "mode": "markers",
                "x": [t for t, _ in sel],
                "y": [i for _, i in sel],
                "name": "selected",
                "hoverinfo": "skip",
                "marker": {"symbol": "square-open", "size": 7, "color": "#ffffff", "line": {"width": 1.5}},
            }
        )
    lay = th.layout(
        "Cluster timeline · role cluster of each agent per step"
        + (f" · {len(sel)} selected agent-steps of this recording outlined" if sel else ""),
        height=height,
        margin={"l": 120, "r": 16, "t": 40, "b": 36},
        showlegend=False,
        xaxis=th.axis(range=[-0.5, view.T - 0.5], title={"text": "step"}, showgrid=False, anchor="y2"),
        yaxis=th.axis(
            domain=[0.34, 1.0],
            autorange="reversed",
            showgrid=False,
            tickfont={"size": 10, "color": th.MUTED},
            tickmode="array",
            tickvals=list(range(view.N)),
            ticktext=timeline_row_names(view, agent),
        ),
        yaxis2=th.axis(domain=[0.0, 0.26], anchor="x", nticks=3, title={"text": ""}, range=[qlo, 1.0]),
        annotations=[
            {
                "text": "silhouette",
                "xref": "paper",
                "yref": "paper",
                "x": 0,
                "y": 0.27,
                "xanchor": "right",
                "yanchor": "bottom",
                "showarrow": False,
                "font": {"size": 11, "color": th.ACCENT},
            }
        ]
        + (
            []
            if finite.any()
            else [
                {
                    "text": "silhouette undefined at every step (too few alive agents per cluster)",
                    "xref": "paper",
                    "yref": "paper",
                    "x": 0.5,
                    "y": 0.12,
                    "showarrow": False,
                    "font": {"size": 11, "color": th.MUTED},
                }
            ]
        ),
    )
    add_caption(lay, f"{view.cluster_caption()} · silhouette in {view.cluster_symbol}")
    return {"data": data, "layout": lay}


# ------------------------------------------------------------------ attention
def head_weights(arr_heads: np.ndarray, mean: np.ndarray, head) -> np.ndarray:
    """Select 'mean' (precomputed mean over heads) or one head from [..., heads, E]."""
    if head in (None, "mean", "all"):
        return mean
    return arr_heads[..., int(head), :]


def _head_label(view, head) -> str:
    if head in (None, "mean", "all"):
        return f"mean over {view.n_heads} heads"
    return f"head {int(head)}"


def attention_heatmap(view: RecordingView, agent: int, head="mean", height: int = 380) -> dict:
    """Entity attention of one agent through the episode: entities x steps ("all": one panel per
    head, side by side). The steps after the agent's death are shaded."""
    if head == "all":
        H = view.n_heads
        fig = None
        for h in range(H):
            part = _time_heatmap(
                view,
                view.ent_att[:, agent, h],
                view.entity_names[agent],
                f"head {h}",
                f"head {h}",
                "",
                height,
                axis_index=h,
                n_panels=H,
                death=view.death_step(agent),
            )
            if fig is None:
                fig = part
            else:
                fig["data"] += part["data"]
                fig["layout"]["shapes"] += part["layout"]["shapes"]
                fig["layout"]["annotations"] += part["layout"]["annotations"]
                # only the panel's own axes: its layout also holds the theme's default xaxis / yaxis
                fig["layout"].update({k: v for k, v in part["layout"].items() if re.fullmatch(r"[xy]axis\d+", k)})
        fig["layout"]["title"]["text"] = f"Entity attention · {view.agent_label(agent)} · each of {H} heads"
        return fig
    w = head_weights(view.ent_att[:, agent], view.ent_att_mean[:, agent], head)  # [T, E]
    return _time_heatmap(
        view,
        w,
        view.entity_names[agent],
        "attention",
        "attention",
        f"Entity attention · {view.agent_label(agent)} · {_head_label(view, head)}",
        height,
        death=view.death_step(agent),
    )


def mixer_heatmap(view: RecordingView, agent: int, height: int = 380) -> dict:
    w = view.mixer_att[:, agent]  # [T, X]
    return _time_heatmap(
        view,
        w,
        view.mixer_names,
        "mixer",
        "mixer attention",
        f"Mixer attention · query {view.agent_label(agent)} over state tokens",
        height,
        death=view.death_step(agent),
    )


def _time_heatmap(
    view: RecordingView,
    w: np.ndarray,
    names: list[str],
    name: str,
    value_label: str,
    title: str,
    height: int,
    axis_index: int = 0,
    n_panels: int = 1,
    death: int | None = None,
) -> dict:
    """Steps x named rows heatmap of attention weights w [T, rows]; panel `axis_index` of
    `n_panels` side by side (sharing the row names); steps from `death` on shaded."""
    ax = "" if axis_index == 0 else str(axis_index + 1)
    gap = 0.035  # room between panels for the last step tick of one and the first of the next
    wdt = (1 - gap * (n_panels - 1)) / n_panels
    dom = [axis_index * (wdt + gap), axis_index * (wdt + gap) + wdt]
    data = [
        {
            "type": "heatmap",
            "z": w.T,
            "x": np.arange(view.T),
            "y": names,
            "colorscale": th.ATTENTION_SCALE,
            "zmin": 0,
            "zmax": float(max(np.nanmax(w), 1e-6)) if w.size else 1,
            "name": name,
            "xaxis": f"x{ax}",
            "yaxis": f"y{ax}",
            "showscale": axis_index == n_panels - 1,
            "hovertemplate": f"step %{{x}}<br>%{{y}}<br>{value_label} %{{z:.3f}}<extra></extra>",
            "colorbar": {"thickness": 12, "outlinewidth": 0, "tickfont": {"color": th.MUTED, "size": 11}},
        }
    ]
    shapes, notes = [], []
    if death is not None:
        shapes.append(
            {
                "type": "rect",
                "xref": f"x{ax}",
                "yref": f"y{ax} domain",
                "x0": death - 0.5,
                "x1": view.T - 0.5,
                "y0": 0,
                "y1": 1,
                "fillcolor": "rgba(13,17,23,0.72)",
                "line": {"width": 0},
                "layer": "above",
            }
        )
        if axis_index == 0:
            notes.append(
                {
                    "text": f"† dies at step {death}",
                    "xref": "x",
                    "yref": "paper",
                    "x": death,
                    "y": 1.0,
                    "xanchor": "left",
                    "yanchor": "bottom",
                    "showarrow": False,
                    "font": {"size": 11, "color": th.ENEMY_EDGE},
                }
            )
    lay = th.layout(
        title,
        height=height,
        margin={"l": 130, "r": 16, "t": 40, "b": 36 if n_panels == 1 else 48},
        shapes=shapes,
        annotations=notes,
    )
    # several panels: each names its head in its own axis title, under its tick labels
    lay[f"xaxis{ax}"] = th.axis(
        range=[-0.5, view.T - 0.5],
        title={"text": "step" if n_panels == 1 else f"{name} · step", "standoff": 4},
        showgrid=False,
        domain=dom,
        anchor=f"y{ax}",
        **({"nticks": 4} if n_panels > 1 else {}),
    )
    lay[f"yaxis{ax}"] = th.axis(
        autorange="reversed",
        showgrid=False,
        anchor=f"x{ax}",
        showticklabels=axis_index == 0,
        tickfont={"size": 10, "color": th.MUTED},
        **({"matches": "y"} if axis_index else {}),
    )
    return {"data": data, "layout": lay}


BAR_DEAD_OPACITY = 0.3  # the bar of a dead entity / token


def _bars(names, series, title, height, alive_mask=None, xmax=None):
    data = []
    for label, w, colour in series:
        op = np.where(alive_mask, 1.0, BAR_DEAD_OPACITY) if alive_mask is not None else 1.0
        data.append(
            {
                "type": "bar",
                "orientation": "h",
                "x": np.asarray(w),
                "y": names,
                "name": label,
                "marker": {"color": colour, "opacity": op},
                "hovertemplate": "%{y}<br>" + label + ": %{x:.3f}<extra></extra>",
            }
        )
    lay = th.layout(
        title,
        height=height,
        barmode="group",
        bargap=0.25,
        margin={"l": 130, "r": 16, "t": 64 if len(series) > 1 else 40, "b": 40},
        showlegend=len(series) > 1,
        xaxis=th.axis(range=[0, xmax] if xmax else None, title={"text": "weight"}),
        yaxis=th.axis(autorange="reversed", showgrid=False, tickfont={"size": 10, "color": th.MUTED}),
        legend={
            "orientation": "h",
            "x": 0,
            "y": 1.0,
            "xanchor": "left",
            "yanchor": "bottom",
            "font": {"color": th.MUTED, "size": 10},
        },
    )
    return {"data": data, "layout": lay}


def _dead_note(view: RecordingView, agent: int, s: int, title: str, height: int) -> dict | None:
    """A dead agent attends to nothing: say so instead of drawing empty bars."""
    if view.agent_alive[s, agent]:
        return None
    d = view.death_step(agent)
    return th.message_figure(
        f"† {view.agent_label(agent)} is dead at step {s} (died at step {d})", title=title, height=height
    )


def attention_bars(view: RecordingView, agent: int, head="mean", step: int = 0, height: int = 380) -> dict:
    s = int(min(max(step, 0), view.T - 1))
    dead = _dead_note(view, agent, s, f"At step {s} · {view.agent_label(agent)}", height)  # title without heads
    if dead:
        return dead
    names = view.entity_names[agent]
    alive = view.alive[min(s, view.alive.shape[0] - 1), view.ent_unit[agent]]
    if head == "all":
        series = [(f"head {h}", view.ent_att[s, agent, h], th.AGENTS[h % len(th.AGENTS)]) for h in range(view.n_heads)]
        xmax = float(attention_bars_xmax(view, agent, s))
    else:
        w = head_weights(view.ent_att[s, agent], view.ent_att_mean[s, agent], head)
        series = [(_head_label(view, head), w, th.ACCENT)]
        xmax = None
    return _bars(names, series, attention_bars_title(view, agent, head, s), height, alive_mask=alive, xmax=xmax)


def attention_bars_title(view: RecordingView, agent: int, head, s: int) -> str:
    return f"At step {s} · {view.agent_label(agent)} · " + (_head_label(view, head) if head != "all" else "all heads")


def attention_bars_xmax(view: RecordingView, agent: int, s) -> np.ndarray:
    """The x range of the all-heads bars at step(s) s: the largest weight of any head, padded."""
    return view.ent_att[s, agent].max(axis=(-2, -1)) * 1.1


def mixer_bars_title(view: RecordingView, agent: int, s: int) -> str:
    return f"Mixer at step {s} · query {view.agent_label(agent)}"


def mixer_bars(view: RecordingView, agent: int, step: int = 0, height: int = 380) -> dict:
    s = int(min(max(step, 0), view.T - 1))
    dead = _dead_note(view, agent, s, mixer_bars_title(view, agent, s), height)
    if dead:
        return dead
    alive = np.concatenate([[True], view.alive[s]])
    return _bars(
        view.mixer_names,
        [("mixer attention", view.mixer_att[s, agent], "#4cc9f0")],
        mixer_bars_title(view, agent, s),
        height,
        alive_mask=alive,
    )


# ------------------------------------------------------------------ cross-task comparison
def compare_figure(
    views: list[RecordingView],
    coords: list[np.ndarray],
    mode: str = "task",
    method: str = "PCA",
    extent=None,
    alive_only: bool = False,
    height: int = 560,
    caption: str | None = None,
    explained=(),
    rec_index: list[int] | None = None,
) -> dict:
    """Several recordings in one joint projection, every step, coloured by task, checkpoint or cluster.
    Points carry customdata [recording index in the projection, step, agent] for box / lasso."""
    data = []
    rec_index = list(range(len(views))) if rec_index is None else rec_index
    keys = {"task": lambda v: v.task, "checkpoint": lambda v: v.checkpoint, "recording": lambda v: v.label}
    groups: dict[str, str] = {}
    for r, (v, c) in enumerate(zip(views, coords)):
        T, N = c.shape[:2]
        tt = np.repeat(np.arange(T), N)
        ii = np.tile(np.arange(N), T)
        keep = v.agent_alive[tt, ii] if alive_only else np.ones(len(tt), bool)
        tt, ii = tt[keep], ii[keep]
        cd = np.stack([np.full(len(tt), rec_index[r]), tt, ii], axis=1)
        symbol = th.RECORDING_SYMBOLS[r % len(th.RECORDING_SYMBOLS)]
        hover = np.array([v.label + "<br>" + h for h in v.hover[tt, ii]], dtype=object)
        kind = v.header.get("task_kind", "")
        if mode == "cluster":
            names, colours, order = categories(v, tt, ii, "cluster")
            for cat in order:
                m = names == cat
                if m.any():
                    data.append(
                        {
                            "type": "scatter",
                            "mode": "markers",
                            "name": f"{cat} · {v.task} ep{v.header.get('episode')}",
                            "legendgroup": v.label,
                            "x": c[tt[m], ii[m], 0],
                            "y": c[tt[m], ii[m], 1],
                            "hovertext": hover[m],
                            "hoverinfo": "text",
                            "customdata": cd[m],
                            "marker": {"size": 5, "symbol": symbol, "color": colours[cat], "opacity": 0.6},
                        }
                    )
        else:
            g = keys.get(mode, keys["task"])(v)
            colour = groups.setdefault(g, th.TASKS[len(groups) % len(th.TASKS)])
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "name": f"{v.task} ({kind}) · {v.checkpoint} · s{v.header.get('seed')} ep{v.header.get('episode')}",
                    "x": c[tt, ii, 0],
                    "y": c[tt, ii, 1],
                    "hovertext": hover,
                    "hoverinfo": "text",
                    "customdata": cd,
                    "marker": {"size": 5, "symbol": symbol, "color": colour, "opacity": 0.55},
                }
            )
    xr = [extent[0], extent[1]] if extent else None
    yr = [extent[2], extent[3]] if extent else None
    xt, yt = axis_titles(method, explained)
    n = len(views)
    lay = th.layout(
        f"Cross-task comparison · one {method} fit over {n} recording{'s' if n != 1 else ''}",
        height=height,
        dragmode="select",
        xaxis=th.axis(range=xr, showticklabels=False, title={"text": xt}),
        yaxis=th.axis(range=yr, showticklabels=False, title={"text": yt}),
        legend={
            "orientation": "v",
            "x": 1.0,
            "xanchor": "right",
            "y": 1,
            "bgcolor": "rgba(21,27,35,0.8)",
            "font": {"color": th.TEXT, "size": 11},
        },
        margin={"l": 30, "r": 16, "t": 40, "b": 40},
        uirevision="compare",
    )
    add_caption(lay, caption if caption is not None else (_caption(views[0], method, mode) if views else ""))
    ckpts = sorted({v.checkpoint for v in views})
    if len(ckpts) > 1:
        lay.setdefault("annotations", []).append(
            {
                "text": "⚠ different checkpoints (" + ", ".join(ckpts) + "): each has its own role space, "
                "so positions compare within a checkpoint only",
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": 0,
                "y": 1.0,
                "yshift": 18,
                "xanchor": "left",
                "yanchor": "bottom",
                "font": {"color": th.ACCENT, "size": 12},
            }
        )
        lay["margin"]["t"] = 78
        lay["title"]["y"] = 0.99
    return {"data": data, "layout": lay}
