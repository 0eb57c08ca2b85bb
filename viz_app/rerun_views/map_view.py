"""The map: units, attacks, the map's border and each agent's entity attention as lines.

Drawn with y pointing up: a unit at simulator (x, y) is drawn at (x, height - y).

Labels are short so 20+ units stay readable: allies `a3 r1` (agent 3, role cluster 1), enemies
`e5`. The full text of a unit ("ally 3 (marine) hp 33/45 role 1 (back-line focus fire) attacks
enemy 5 (marine)") is its `unit` component, shown on hover and in the selection panel.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from mcrr_core.replay.trace import Trace

from .. import palette
from .columns import steps, strips_column
from .paths import ALLIES, ATTACKS, BORDER, ENEMIES, agent_map_attention_path
from .role_names import EpisodeRoles

DEFAULT_RADIUS = 0.5
ARROW_RADIUS = 0.06
BORDER_RADIUS = 0.08
MAP_MARGIN = 2.0  # map units around the units' extent over the episode
ATTENTION_MIN = 0.02  # attention lines below this weight are not drawn
ATTENTION_RADIUS = (0.03, 0.45)  # line radius at weight 0 and at weight 1


def map_size(trace: Trace) -> tuple[float, float]:
    """(width, height) of the map, from the header (else the units' extent)."""
    m = trace.header.get("map") or {}
    width = float(m.get("width") or np.nanmax(trace.unit_pos[..., 0]) + 1.0)
    height = float(m.get("height") or np.nanmax(trace.unit_pos[..., 1]) + 1.0)
    return width, height


def draw_pos(trace: Trace) -> np.ndarray:
    """[T+1, U, 2] positions with y pointing up."""
    pos = trace.unit_pos.astype(np.float32).copy()
    pos[..., 1] = map_size(trace)[1] - pos[..., 1]
    return pos


def unit_radii(trace: Trace) -> np.ndarray:
    """[U] draw radius = the unit type's game radius (units.toml), so sizes are to map scale."""
    from mcrr_core.env.units import UNIT_TYPES_DATA

    names = trace.header.get("unit_type_names") or []
    radii = []
    for t in trace.unit_type:
        name = names[t] if 0 <= t < len(names) else None
        radii.append(UNIT_TYPES_DATA[name].radius if name in UNIT_TYPES_DATA else DEFAULT_RADIUS)
    return np.array(radii, np.float32)


def padded_bounds(points: np.ndarray, margin: float, min_span: float = 1e-3) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1): the extent of points [K, 2] (NaN ignored) plus margin on every side,
    each axis at least min_span wide. No points: the unit square around 0."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return -0.5, 0.5, -0.5, 0.5
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 + margin, min_span / 2)
    return (
        float(centre[0] - half[0]),
        float(centre[0] + half[0]),
        float(centre[1] - half[1]),
        float(centre[1] + half[1]),
    )


def map_bounds(trace: Trace, margin: float = MAP_MARGIN) -> tuple[float, float, float, float]:
    """The view bounds of the map: every living unit over the episode (its disc included) plus margin."""
    pos = draw_pos(trace)
    alive = trace.unit_alive.astype(bool)
    radius = float(unit_radii(trace).max()) if trace.unit_type.size else DEFAULT_RADIUS
    return padded_bounds(pos[alive], margin + radius, min_span=4.0)


def unit_clusters(trace: Trace) -> np.ndarray:
    """[T+1, N] cluster label of every ally at every unit row (row T repeats row T-1)."""
    cs = trace.cluster_step
    if cs.shape[0] == 0:
        return np.full((1, trace.n_agents), -1, np.int32)
    return np.concatenate([cs, cs[-1:]], axis=0)


def short_name(trace: Trace, u: int) -> str:
    """`a3` for ally 3, `e5` for enemy 5."""
    N = trace.n_agents
    return f"a{u}" if u < N else f"e{u - N}"


def unit_labels(trace: Trace) -> np.ndarray:
    """[T+1, U] short labels: allies `a3 r1` (role cluster of that row; `a3` without one), enemies
    `e5`. The role's name is in the unit's details (and at the cluster in the role view)."""
    clusters = unit_clusters(trace)
    U, N = trace.unit_pos.shape[1], trace.n_agents
    rows = []
    for t in range(trace.unit_pos.shape[0]):
        row = []
        for u in range(U):
            tag = f"r{clusters[t, u]}" if u < N and clusters[t, u] >= 0 else ""
            row.append(f"{short_name(trace, u)} {tag}".strip())
        rows.append(row)
    return np.array(rows, dtype=object)


def unit_details(trace: Trace, roles: EpisodeRoles | None = None) -> np.ndarray:
    """[T+1, U] the full text of each unit: name, hp (and shield) of max, role, what it attacks."""
    roles = roles or EpisodeRoles()
    names = trace.header["unit_names"]
    hp, sh, target = trace.unit_hp, trace.unit_shield, trace.unit_target
    hp_max, sh_max = trace.unit_hp_max, trace.unit_shield_max
    clusters = unit_clusters(trace)
    N = trace.n_agents
    rows = []
    for t in range(hp.shape[0]):
        row = []
        for u, name in enumerate(names):
            text = f"{name} hp {hp[t, u]:.0f}/{hp_max[u]:.0f}"
            if sh_max[u] > 0:
                text += f" shield {sh[t, u]:.0f}/{sh_max[u]:.0f}"
            if u < N and clusters[t, u] >= 0:
                name_c = roles.names.get(int(clusters[t, u]))
                text += f" role {clusters[t, u]}" + (f" ({name_c})" if name_c else "")
            v = int(target[t, u])
            if v >= 0:
                verb = "heals" if (u < N) == (v < N) else "attacks"
                text += f" {verb} {names[v]}"
            row.append(text)
        rows.append(row)
    return np.array(rows, dtype=object)


def log_border(trace: Trace, rec: rr.RecordingStream) -> None:
    """map/border: the playable area, static."""
    w, h = map_size(trace)
    rec.log(
        BORDER,
        rr.LineStrips2D(
            [[(0, 0), (w, 0), (w, h), (0, h), (0, 0)]],
            radii=BORDER_RADIUS,
            colors=[palette.rgba(palette.NO_CLUSTER)],
            labels=[f"map {w:.0f} x {h:.0f}"],
            show_labels=False,
        ),
        static=True,
    )


def log_units(trace: Trace, rec: rr.RecordingStream, roles: EpisodeRoles | None = None) -> None:
    """map/units/allies and map/units/enemies: one row per unit state (T+1), living units only
    (a dead unit is absent from its row on, so the viewer stops drawing it)."""
    N = trace.n_agents
    pos = draw_pos(trace)
    alive = trace.unit_alive.astype(bool)
    radii = unit_radii(trace)
    labels, details = unit_labels(trace), unit_details(trace, roles)
    rows = pos.shape[0]
    ally_colors = palette.cluster_rgba(unit_clusters(trace))  # [T+1, N, 4]
    for path, sl in ((ALLIES, slice(0, N)), (ENEMIES, slice(N, None))):
        a = alive[:, sl]
        lengths = a.sum(axis=1)
        colors = ally_colors[a] if path == ALLIES else np.tile(palette.rgba(palette.ENEMY), (int(lengths.sum()), 1))
        cols = rr.Points2D.columns(
            positions=pos[:, sl][a],
            radii=np.broadcast_to(radii[sl], a.shape)[a],
            colors=colors,
            labels=list(labels[:, sl][a]),
        )
        extra = rr.AnyValues.columns(unit=list(details[:, sl][a]))
        rec.send_columns(path, indexes=steps(rows), columns=[*cols.partition(lengths), *extra.partition(lengths)])


def attack_arrows(trace: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(origins [K,2], vectors [K,2], colors [K,4], lengths [T+1]) of the attack/heal arrows:
    at unit row t, one arrow per living unit u with unit_target[t, u] >= 0."""
    N = trace.n_agents
    pos = draw_pos(trace)
    target = trace.unit_target
    active = (target >= 0) & trace.unit_alive.astype(bool)
    t_idx, u_idx = np.nonzero(active)
    v_idx = target[t_idx, u_idx]
    origins = pos[t_idx, u_idx]
    vectors = pos[t_idx, v_idx] - origins
    clusters = unit_clusters(trace)
    colors = np.empty((len(u_idx), 4), np.uint8)
    is_ally = u_idx < N
    colors[is_ally] = palette.cluster_rgba(clusters[t_idx[is_ally], u_idx[is_ally]])
    colors[~is_ally] = palette.rgba(palette.ENEMY)
    heal = (u_idx < N) == (v_idx < N)  # same team: a medivac healing
    colors[heal] = palette.rgba(palette.HEAL)
    return origins, vectors, colors, active.sum(axis=1)


def log_attacks(trace: Trace, rec: rr.RecordingStream) -> None:
    origins, vectors, colors, lengths = attack_arrows(trace)
    cols = rr.Arrows2D.columns(
        origins=origins, vectors=vectors, colors=colors, radii=np.full(len(origins), ARROW_RADIUS, np.float32)
    ).partition(lengths)
    rec.send_columns(ATTACKS, indexes=steps(len(lengths)), columns=cols)


def entity_units(trace: Trace) -> np.ndarray:
    """[N, E] the unit index of entity j in agent i's observation (-1 if its name is no unit)."""
    index = {n: u for u, n in enumerate(trace.header["unit_names"])}
    names = trace.header["entity_names"]
    E = trace.entity_attention.shape[-1]
    out = np.full((trace.n_agents, E), -1, np.int64)
    for i in range(trace.n_agents):
        for j, n in enumerate(names[i][:E]):
            out[i, j] = index.get(n, -1)
    return out


def attention_lines(trace: Trace, i: int, min_weight: float = ATTENTION_MIN):
    """Agent i's entity attention (mean over heads) at each step as lines agent -> entity:
    (strips [K, 2, 2], radii [K], colors [K, 4], lengths [T]). A line per entity with weight
    >= min_weight while agent i is alive; radius and opacity grow with the weight."""
    T = trace.n_steps
    pos = draw_pos(trace)[:T]  # the state each step was decided on
    w = trace.entity_attention[:, i].mean(axis=1)  # [T, E]
    units = entity_units(trace)[i]  # [E]
    alive = trace.unit_alive[:T, i].astype(bool)
    keep = (w >= min_weight) & (units >= 0)[None, :] & alive[:, None]
    t_idx, j_idx = np.nonzero(keep)
    weights = w[t_idx, j_idx]
    strips = np.stack([pos[t_idx, i], pos[t_idx, units[j_idx]]], axis=1)
    lo, hi = ATTENTION_RADIUS
    radii = (lo + (hi - lo) * weights).astype(np.float32)
    colors = np.tile(palette.agent_rgba(i), (len(weights), 1))
    colors[:, 3] = np.clip(80 + 175 * weights / max(float(w.max()), 1e-6), 0, 255).astype(np.uint8)
    return strips, radii, colors, keep.sum(axis=1)


def log_map_attention(trace: Trace, rec: rr.RecordingStream) -> None:
    """map/attention/agent_<i>: LineStrips2D, T rows, one entity per agent so each can be toggled."""
    T = trace.n_steps
    for i in range(trace.n_agents):
        strips, radii, colors, lengths = attention_lines(trace, i)
        cols = rr.LineStrips2D.columns(radii=radii, colors=colors)
        cols = [strips_column(strips).partition(lengths), *cols.partition(lengths)]
        rec.send_columns(agent_map_attention_path(i), indexes=steps(T), columns=cols)
