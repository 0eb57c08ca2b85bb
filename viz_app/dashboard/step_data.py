"""What the page needs to draw any step of the focus recording without asking the server.

A step change (arrow key, slider, Play) is drawn in the browser by assets/step_view.js from two
stores the server fills once:

    episode_data(view, coords, ...)   when the recording, projection, colouring, trail or the map's
                                      "show dead units" change: per-step tables of the role plot
                                      (coords [C][N][2], colour category [C][N], dead [C][N], hover
                                      [C][N]) and of the map (positions [T][U][2], alive, targets,
                                      health, agent colours, hover [T][U]), the step info lines, and
                                      each figure's layout and trace styles;
    agent_data(view, agent, head, ...) when the inspected agent or the heads change: the agent's
                                      attention lines on the map per step and the per-step
                                      attention / mixer bar figures.

The layouts, trace styles (figures.ROLE_TRACES, figures.MAP_TRACES), colours (theme / palette)
and hover texts all come from figures.py and data.py, the same ones the server's own figures
use (figures.role_figure / map_figure), so a step drawn in the browser looks like the server's
figure of that step; the page script only picks the step's rows and fills the arrays. Floats are
rounded (coordinates to 4 decimals, map positions to 3) to keep the stores small.
"""

from __future__ import annotations

import numpy as np

from . import figures as fg
from . import theme as th
from .data import RecordingView


def plain(x):
    """numpy arrays and scalars inside dicts / lists -> JSON-ready Python lists and numbers (the
    json C encoder is many times faster on lists than plotly's encoder on arrays)."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def _rounded(a: np.ndarray, decimals: int) -> list:
    """Rounded floats as lists, NaN as None (JSON null: a gap in a Plotly line)."""
    a = np.round(np.asarray(a, dtype=np.float64), decimals).astype(object)
    a[np.isnan(a.astype(np.float64))] = None
    return a.tolist()


def step_info(view: RecordingView, coords: np.ndarray | None, s: int) -> str:
    """The line under the step label: alive counts, reward, Q_tot, the cluster silhouette (in the
    clustered space and, with a projection, in the shown plane)."""
    from .roles_tab import step_plane_silhouette

    plane_q = None if coords is None else step_plane_silhouette(coords, view.cluster, s)
    n_alive = int(view.alive[s, : view.N].sum()), int(view.alive[s, view.N :].sum())
    q = view.quality[s]
    to_go = "" if view.return_to_go is None else f" (discounted return to go {view.return_to_go[s]:.2f})"
    return (
        f"{n_alive[0]} vs {n_alive[1]} alive · reward {view.reward[s]:.3f} · Q_tot {view.q_tot[s]:.2f}{to_go} · "
        f"silhouette {'—' if not np.isfinite(q) else f'{q:.2f}'} in {view.cluster_symbol}"
        + ("" if plane_q is None else f", {'—' if not np.isfinite(plane_q) else f'{plane_q:.2f}'} in the plane")
    )


def role_tables(view: RecordingView, coords: np.ndarray, mode: str, trail: int, layout: dict, title: str) -> dict:
    """The role plot of every covered step: [C][N] tables and the figure's styles (C = steps the
    projection covers)."""
    C, N = int(min(coords.shape[0], view.T)), view.N
    tt = np.repeat(np.arange(C), N)
    ii = np.tile(np.arange(N), C)
    names, colours, order = fg.categories(view, tt, ii, mode)
    index = {n: k for k, n in enumerate(order)}
    cat = np.array([index[n] for n in names], dtype=np.int64).reshape(C, N)
    return {
        "layout": layout,
        "title": title,
        "covered": C,
        "xy": _rounded(coords[:C], 4),
        "cat": cat.tolist(),
        "cats": [[n, colours.get(n, th.MUTED)] for n in order],
        "dead": (~view.agent_alive[:C]).astype(np.int8).tolist(),
        "hover": view.hover[:C].tolist(),
        "size": fg.role_marker_sizes(view).tolist(),
        "trail": int(trail),
        "traces": fg.ROLE_TRACES,
        "trail_opacity": list(fg.ROLE_TRAIL_OPACITY),
        "dead_opacity": fg.ROLE_DEAD_OPACITY,
        "grow": fg.ROLE_SELECTED_GROW,
    }


def map_tables(view: RecordingView, show_dead: bool, layout: dict) -> dict:
    """The map of every step: [T][U] tables and the figure's styles."""
    T, N = view.T, view.N
    U = view.alive.shape[1]
    sizes, symbols = fg.map_unit_style(view)
    colour = [[fg.map_agent_colour(view, t, u) for u in range(N)] for t in range(T)]
    hover = [[fg.map_hover(view, t, u) for u in range(U)] for t in range(T)]
    units = np.arange(U)
    enemy_numbers = []  # [T] the enemy-number labels of the step's shown enemies, or None
    for t in range(T):
        shown = units[view.alive[t] | bool(show_dead)]
        enemy, ally = shown[shown >= N], shown[shown < N]
        enemy_numbers.append(fg.map_enemy_numbers(view, view.pos[t], enemy, ally) if len(enemy) else None)
    return {
        "layout": layout,
        "title": fg.MAP_TITLE,
        "N": N,
        "pos": _rounded(view.pos[:T], 3),
        "alive": view.alive[:T].astype(np.int8).tolist(),
        "target": view.target[:T].astype(np.int64).tolist(),
        "hp": _rounded(view.hp_frac[:T], 3),
        "colour": colour,
        "dead_colour": th.DEAD,
        "hover": hover,
        "enemy_numbers": enemy_numbers,
        "size": sizes,
        "symbol": symbols,
        "show_dead": bool(show_dead),
        "traces": fg.MAP_TRACES,
        "attention_width": list(fg.MAP_ATTENTION_WIDTH),
        "attention_top_k": fg.MAP_ATTENTION_TOP_K,
        "hp_bar": list(fg.MAP_HP_BAR),
        "agent_line": {k: list(v) for k, v in fg.MAP_AGENT_LINE.items()},
        "opacity": {k: list(v) for k, v in fg.MAP_OPACITY.items()},
    }


def episode_data(
    view: RecordingView,
    coords: np.ndarray | None,
    role_layout: dict | None,
    role_message: dict | None,
    mode: str,
    trail: int,
    method: str,
    show_dead: bool,
    map_layout: dict,
    key: str,
) -> dict:
    """Everything of the focus recording that changes with the step but not with the inspected
    agent. `role_layout` is the server's role figure layout (figures.role_figure: axes fixed to the
    projection's extent for the episode); `role_message` the figure shown instead while there is
    no projection to draw."""
    out = {
        "key": key,
        "T": view.T,
        "info": [step_info(view, coords, s) for s in range(view.T)],
        "live": view.running,
        "map": map_tables(view, show_dead, map_layout),
        "role": None,
        "role_message": plain(role_message) if role_message is not None else None,
    }
    if coords is not None and role_layout is not None:
        title = fg.ROLE_TITLE.format(method=method, kind=view.points_kind, step="{step}")
        out["role"] = role_tables(view, coords, mode, trail, plain(role_layout), title)
    return out


def agent_data(view: RecordingView, agent: int, head: str, attention_lines: bool, key: str = "") -> dict:
    """What changes with the step and the inspected agent: its strongest attention per step
    ([T] lists of [unit, weight, hover], drawn as map lines while it lives) and the per-step
    attention and mixer bar figures (figures.attention_bars / mixer_bars)."""
    att = None
    if attention_lines:
        w_heads = "mean" if head == "all" else head
        att = [
            [
                list(x)
                for x in fg.map_attention(
                    view,
                    agent,
                    t,
                    fg.head_weights(view.ent_att[t, agent], view.ent_att_mean[t, agent], w_heads),
                    fg.MAP_ATTENTION_TOP_K,
                )
            ]
            if view.alive[t, agent]
            else []
            for t in range(view.T)
        ]
    return {
        "key": key,
        "agent": int(agent),
        "agent_name": view.agent_label(agent),
        "attention": att,
        "bars": attention_bar_tables(view, agent, head),
        "mbars": mixer_bar_tables(view, agent),
    }


def _bar_tables(view, agent, figure_at, weights, alive, titles, xmax=None) -> dict:
    """Per-step bars as one figure (figure_at(step): figures.attention_bars / mixer_bars at the
    agent's first living step) and per-step arrays: x [T][series][bars] (weights), opacity
    [T][bars] (dead entities faded), titles [T], the x range [T] when it changes with the step,
    and the figures of the steps at which the agent is dead (they say so instead)."""
    T = view.T
    living = view.agent_alive[:T, agent]
    first = int(np.argmax(living)) if living.any() else 0
    return {
        "template": plain(figure_at(first)),
        "x": _rounded(weights, 4),
        "opacity": np.where(alive, 1.0, fg.BAR_DEAD_OPACITY).tolist(),
        "title": titles,
        "xmax": None if xmax is None else _rounded(xmax, 4),
        "dead": {str(t): plain(figure_at(t)) for t in np.nonzero(~living)[0].tolist()},
    }


def attention_bar_tables(view: RecordingView, agent: int, head: str) -> dict:
    T = view.T
    if head == "all":
        w, xmax = view.ent_att[:T, agent], fg.attention_bars_xmax(view, agent, slice(0, T))  # [T, heads, E]
    else:
        w = fg.head_weights(view.ent_att[:T, agent], view.ent_att_mean[:T, agent], head)[:, None, :]  # [T, 1, E]
        xmax = None
    alive = view.alive[:T, view.ent_unit[agent]]  # [T, E]
    titles = [fg.attention_bars_title(view, agent, head, t) for t in range(T)]
    return _bar_tables(view, agent, lambda t: fg.attention_bars(view, agent, head, t), w, alive, titles, xmax)


def mixer_bar_tables(view: RecordingView, agent: int) -> dict:
    T = view.T
    alive = np.concatenate([np.ones((T, 1), bool), view.alive[:T]], axis=1)  # [T, 1 + U]: the state token first
    titles = [fg.mixer_bars_title(view, agent, t) for t in range(T)]
    w = view.mixer_att[:T, agent][:, None, :]  # [T, 1, X]
    return _bar_tables(view, agent, lambda t: fg.mixer_bars(view, agent, t), w, alive, titles)
