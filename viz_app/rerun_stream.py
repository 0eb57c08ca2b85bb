"""Stream replay traces to Rerun: live (spawned viewer, gRPC address) or to an .rrd file.

One episode (one Trace) = one Rerun *recording* (application id "mcrr-replay", recording id
"<checkpoint>-<task>-s<seed>-ep<k>"), so the viewer lists every episode of a replay in its
recordings panel and shows each with the same layout (the blueprint belongs to the application
id). Everything is sent column-wise (`rr.send_columns`) on one sequence timeline `step`:

    unit state rows t = 0..T   (state before step t; row T = after the last step)
    per-step rows  t = 0..T-1  (what the agents did at step t, from the state of row t)

Entity tree (the constants below; docs/replay.md has the full table):
    map/units/allies          Points2D, T+1 rows, living allies only, coloured by role cluster
    map/units/enemies         Points2D, T+1 rows, living enemies only, one neutral red
    map/attacks               Arrows2D, T+1 rows, attacker -> unit_target (heals in green)
    roles/embedding           Points2D, T rows, PCA (fitted once per episode) of z (or e if R=0)
    attention/agent_<i>/entities   BarChart, T rows, entity attention averaged over heads
    attention/agent_<i>/heads      Tensor heads x entities, T rows
    attention/agent_<i>/entity_names  TextDocument (static): bar index -> entity
    attention/mixer           Tensor agents x tokens, T rows
    attention/mixer_tokens    TextDocument (static): token index -> name
    q/agent_<i>               Scalars q_chosen, T rows (NaN while the agent is dead)
    episode/reward, episode/q_tot, episode/return, episode/cluster_quality   Scalars, T rows
    episode/return_to_go      Scalars, T rows: discounted return from the step on (what Q_tot
                              estimates; in the Episode chart beside it); traces with a header gamma only
    episode/info              TextDocument (static): task, checkpoint, won, return, legend

The map is drawn with y pointing up: a unit at simulator (x, y) is drawn at (x, height - y).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from mcrr_core.replay.trace import Trace

APPLICATION_ID = "mcrr-replay"
TIMELINE = "step"

# Entity paths (chosen once; tests and docs use these names)
ALLIES = "map/units/allies"
ENEMIES = "map/units/enemies"
ATTACKS = "map/attacks"
ROLE_EMBEDDING = "roles/embedding"
MIXER_ATTENTION = "attention/mixer"
MIXER_TOKENS = "attention/mixer_tokens"
REWARD = "episode/reward"
Q_TOT = "episode/q_tot"
RETURN = "episode/return"
RETURN_TO_GO = "episode/return_to_go"
CLUSTER_QUALITY = "episode/cluster_quality"
INFO = "episode/info"


def agent_attention_path(i: int) -> str:
    return f"attention/agent_{i}/entities"


def agent_heads_path(i: int) -> str:
    return f"attention/agent_{i}/heads"


def agent_entity_names_path(i: int) -> str:
    return f"attention/agent_{i}/entity_names"


def agent_q_path(i: int) -> str:
    return f"q/agent_{i}"


# Colours (RGBA). Role clusters: tab10 without its red and grey, so no role looks like an enemy.
PALETTE = np.array([
    (31, 119, 180, 255),    # blue
    (255, 127, 14, 255),    # orange
    (44, 160, 44, 255),     # green
    (148, 103, 189, 255),   # purple
    (140, 86, 75, 255),     # brown
    (227, 119, 194, 255),   # pink
    (188, 189, 34, 255),    # olive
    (23, 190, 207, 255),    # cyan
], dtype=np.uint8)
PALETTE_NAMES = ("blue", "orange", "green", "purple", "brown", "pink", "olive", "cyan")
NO_CLUSTER_COLOR = np.array((150, 150, 150, 255), np.uint8)   # label -1 (dead / not clustered)
ENEMY_COLOR = np.array((205, 65, 60, 255), np.uint8)
HEAL_COLOR = np.array((80, 220, 120, 255), np.uint8)
DEFAULT_RADIUS = 0.5
ARROW_RADIUS = 0.06
EMBEDDING_RADIUS = 0.04   # in PCA units (the projection is scaled to unit spread below)


def cluster_colors(labels) -> np.ndarray:
    """RGBA uint8 [..., 4] for cluster labels [...]: label c -> PALETTE[c % 8], -1 -> grey.
    A fixed mapping: the same cluster id always gets the same colour, in every episode."""
    labels = np.asarray(labels, dtype=np.int64)
    out = PALETTE[np.mod(labels, len(PALETTE))]
    out[labels < 0] = NO_CLUSTER_COLOR
    return out


def unit_radii(trace: Trace) -> np.ndarray:
    """[U] draw radius = the unit type's game radius (units.toml), so sizes are to map scale."""
    try:
        from mcrr_core.env.units import UNIT_TYPES_DATA
    except ImportError:   # pragma: no cover - mcrr_core always ships it
        UNIT_TYPES_DATA = {}
    names = trace.header.get("unit_type_names") or []
    radii = []
    for t in trace.unit_type:
        name = names[t] if 0 <= t < len(names) else None
        radii.append(UNIT_TYPES_DATA[name].radius if name in UNIT_TYPES_DATA else DEFAULT_RADIUS)
    return np.array(radii, np.float32)


# --------------------------------------------------------------------------- helpers

def _steps(n: int) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, sequence=np.arange(n, dtype=np.int64))]


def _map_height(trace: Trace) -> float:
    m = trace.header.get("map") or {}
    if m.get("height"):
        return float(m["height"])
    return float(np.nanmax(trace.unit_pos[..., 1])) + 1.0


def _draw_pos(trace: Trace) -> np.ndarray:
    """[T+1, U, 2] positions with y pointing up."""
    pos = trace.unit_pos.astype(np.float32).copy()
    pos[..., 1] = _map_height(trace) - pos[..., 1]
    return pos


def _unit_clusters(trace: Trace) -> np.ndarray:
    """[T+1, N] cluster label of every ally at every unit row (row T repeats row T-1)."""
    cs = trace.cluster_step
    if cs.shape[0] == 0:
        return np.full((1, trace.n_agents), -1, np.int32)
    return np.concatenate([cs, cs[-1:]], axis=0)


@lru_cache(maxsize=None)
def _tensor_component(kind: str):
    """(descriptor, arrow type) of the tensor-valued component of rr.Tensor / rr.BarChart."""
    if kind == "tensor":
        batch = rr.Tensor(np.zeros((1, 1), np.float32), dim_names=["a", "b"]).as_component_batches()
        want = "Tensor:data"
    else:
        batch = rr.BarChart(np.zeros(1, np.float32)).as_component_batches()
        want = "BarChart:values"
    for b in batch:
        if str(b.component_descriptor()) == want or want in repr(b.component_descriptor()):
            return b.component_descriptor(), b.as_arrow_array().type
    raise RuntimeError(f"rerun {rr.__version__}: no {want} component found")  # pragma: no cover


class _ArrowBatch:
    def __init__(self, descriptor, array: pa.Array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self):
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


def tensor_column(stacked: np.ndarray, dim_names=None, kind: str = "tensor") -> rr.ComponentColumn:
    """One tensor per row (stacked [rows, *shape], float32) as a column for send_columns.

    Rerun 0.41's `Tensor.columns` / `BarChart.columns` accept one tensor only ("Tensors do not
    support batches"), and building rows one archetype at a time costs ~0.6 ms each; this
    builds the same Arrow TensorData struct for all rows at once (test_rerun_stream checks it
    equals Rerun's own serialisation of each row)."""
    descriptor, dtype = _tensor_component(kind)
    x = np.ascontiguousarray(stacked, dtype=np.float32)
    rows, inner = x.shape[0], x.shape[1:]
    size = int(np.prod(inner)) if inner else 1
    shape = pa.ListArray.from_arrays(
        pa.array(np.arange(rows + 1, dtype=np.int32) * len(inner)),
        pa.array(np.tile(np.array(inner, np.uint64), rows), type=pa.uint64()), type=dtype.field("shape").type)
    if dim_names is None:
        names = pa.nulls(rows, type=dtype.field("names").type)
    else:
        dim_names = [str(n) for n in dim_names]
        if len(dim_names) != len(inner):
            raise ValueError(f"{len(dim_names)} dim names for a {len(inner)}-d tensor")
        names = pa.ListArray.from_arrays(pa.array(np.arange(rows + 1, dtype=np.int32) * len(inner)),
                                         pa.array(dim_names * rows, type=pa.string()),
                                         type=dtype.field("names").type)
    union = dtype.field("buffer").type
    fields = list(union)
    k = [f.name for f in fields].index("F32")
    children = [pa.nulls(0, type=f.type) for f in fields]
    children[k] = pa.ListArray.from_arrays(pa.array(np.arange(rows + 1, dtype=np.int32) * size),
                                           pa.array(x.reshape(-1)), type=fields[k].type)
    type_ids = pa.array(np.full(rows, union.type_codes[k], np.int8))
    offsets = pa.array(np.arange(rows, dtype=np.int32))
    buffer = pa.Array.from_buffers(type=union, length=rows,
                                   buffers=[None, type_ids.buffers()[1], offsets.buffers()[1]], children=children)
    data = pa.StructArray.from_arrays([shape, names, buffer], fields=list(dtype))
    return rr.ComponentColumn(descriptor, _ArrowBatch(descriptor, data))


def pca_2d(x: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project x [..., D] to 2-D with one PCA fitted on the rows where mask [...] is True.
    Returns (points [..., 2] scaled so the fitted rows have unit std on axis 0, explained
    variance ratio [2]). Signs fixed (largest loading positive) so the result is deterministic."""
    lead, D = x.shape[:-1], x.shape[-1]
    flat = x.reshape(-1, D).astype(np.float64)
    fit = flat[mask.reshape(-1)] if mask is not None else flat
    out = np.zeros((flat.shape[0], 2), np.float32)
    ratio = np.zeros(2, np.float32)
    if D == 0 or fit.shape[0] == 0:
        return out.reshape(*lead, 2), ratio
    mean = fit.mean(axis=0)
    centred = fit - mean
    # eigen-decomposition of the small D x D scatter matrix, on one BLAS thread: a multi-threaded
    # SVD of the [rows, D] matrix took ~0.2 s on a busy 2-core machine instead of ~1 ms
    with _one_blas_thread():
        scatter = centred.T @ centred
        evals, evecs = np.linalg.eigh(scatter)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    comps = np.zeros((2, D))
    n = min(2, D)
    comps[:n] = evecs[:, :n].T
    for j in range(n):
        if comps[j, np.argmax(np.abs(comps[j]))] < 0:
            comps[j] = -comps[j]
    if evals.sum() > 0:
        ratio[:n] = (evals[:n] / evals.sum()).astype(np.float32)
    proj = (flat - mean) @ comps.T
    scale = proj[mask.reshape(-1)][:, 0].std() if mask is not None and mask.any() else proj[:, 0].std()
    if scale > 1e-12:
        proj = proj / scale
    out[:] = proj
    return out.reshape(*lead, 2), ratio


def _one_blas_thread():
    try:
        from threadpoolctl import threadpool_limits
        return threadpool_limits(limits=1)
    except ImportError:   # pragma: no cover - scikit-learn depends on threadpoolctl
        import contextlib
        return contextlib.nullcontext()


def _md_table(rows: list[tuple[str, str]], head=("", "")) -> str:
    lines = [f"| {head[0]} | {head[1]} |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------- blueprint

def make_blueprint(trace: Trace) -> rrb.Blueprint:
    """Map + episode scalars | role embedding + Q | attention tabs + info."""
    N = trace.n_agents
    m = trace.header.get("map") or {}
    width = float(m.get("width") or np.nanmax(trace.unit_pos[..., 0]) + 1)
    height = _map_height(trace)
    map_view = rrb.Spatial2DView(name="Map (colour = role cluster)", origin="/map",
                                 visual_bounds=rrb.VisualBounds2D(x_range=[0, width], y_range=[0, height]))
    attention_tabs = [rrb.BarChartView(name=f"agent {i} attention", origin=f"/{agent_attention_path(i)}")
                      for i in range(N)]
    detail_tabs = [rrb.TextDocumentView(name="episode", origin=f"/{INFO}"),
                   rrb.TensorView(name="mixer attention (agents x tokens)", origin=f"/{MIXER_ATTENTION}"),
                   rrb.TextDocumentView(name="mixer tokens", origin=f"/{MIXER_TOKENS}")]
    detail_tabs += [rrb.TensorView(name=f"agent {i} heads x entities", origin=f"/{agent_heads_path(i)}")
                    for i in range(N)]
    detail_tabs += [rrb.TextDocumentView(name=f"agent {i} entities", origin=f"/{agent_entity_names_path(i)}")
                    for i in range(N)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(map_view, rrb.TimeSeriesView(name="Episode", origin="/episode"), row_shares=[3, 2]),
            rrb.Vertical(rrb.Spatial2DView(name="Role embedding (PCA)", origin="/roles"),
                         rrb.TimeSeriesView(name="Q of the chosen action", origin="/q"), row_shares=[3, 2]),
            rrb.Vertical(rrb.Tabs(*attention_tabs), rrb.Tabs(*detail_tabs)),
            column_shares=[3, 3, 2]),
        collapse_panels=False)


def log_blueprint(trace: Trace, rec: rr.RecordingStream, make_active: bool = True) -> None:
    rec.send_blueprint(make_blueprint(trace), make_active=make_active, make_default=True)


# --------------------------------------------------------------------------- log_* (one per kind)

def unit_labels(trace: Trace) -> np.ndarray:
    """[T+1, U] labels like "ally 2 (zealot) hp 31 sh 20 role 1"."""
    names = trace.header["unit_names"]
    hp, sh = trace.unit_hp, trace.unit_shield
    shield_max = trace.unit_shield_max
    N = trace.n_agents
    clusters = _unit_clusters(trace)
    rows = []
    for t in range(hp.shape[0]):
        row = []
        for u, name in enumerate(names):
            text = f"{name} hp {hp[t, u]:.0f}"
            if shield_max[u] > 0:
                text += f" sh {sh[t, u]:.0f}"
            if u < N and clusters[t, u] >= 0:
                text += f" role {clusters[t, u]}"
            row.append(text)
        rows.append(row)
    return np.array(rows, dtype=object)


def log_units(trace: Trace, rec: rr.RecordingStream) -> None:
    """map/units/allies and map/units/enemies: one row per unit state (T+1), living units only
    (a dead unit is absent from its row on, so the viewer stops drawing it)."""
    N = trace.n_agents
    pos = _draw_pos(trace)
    alive = trace.unit_alive.astype(bool)
    radii = unit_radii(trace)
    labels = unit_labels(trace)
    rows = pos.shape[0]
    ally_colors = cluster_colors(_unit_clusters(trace))            # [T+1, N, 4]
    for path, sl in ((ALLIES, slice(0, N)), (ENEMIES, slice(N, None))):
        a = alive[:, sl]
        lengths = a.sum(axis=1)
        colors = ally_colors[a] if path == ALLIES else np.tile(ENEMY_COLOR, (int(lengths.sum()), 1))
        cols = rr.Points2D.columns(
            positions=pos[:, sl][a], radii=np.broadcast_to(radii[sl], a.shape)[a],
            colors=colors, labels=list(labels[:, sl][a])).partition(lengths)
        rec.send_columns(path, indexes=_steps(rows), columns=cols)


def attack_arrows(trace: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(origins [K,2], vectors [K,2], colors [K,4], lengths [T+1]) of the attack/heal arrows:
    at unit row t, one arrow per living unit u with unit_target[t, u] >= 0."""
    N = trace.n_agents
    pos = _draw_pos(trace)
    target = trace.unit_target
    active = (target >= 0) & trace.unit_alive.astype(bool)
    t_idx, u_idx = np.nonzero(active)
    v_idx = target[t_idx, u_idx]
    origins = pos[t_idx, u_idx]
    vectors = pos[t_idx, v_idx] - origins
    clusters = _unit_clusters(trace)
    colors = np.empty((len(u_idx), 4), np.uint8)
    is_ally = u_idx < N
    colors[is_ally] = cluster_colors(clusters[t_idx[is_ally], u_idx[is_ally]])
    colors[~is_ally] = ENEMY_COLOR
    heal = (u_idx < N) == (v_idx < N)      # same team: a medivac healing
    colors[heal] = HEAL_COLOR
    return origins, vectors, colors, active.sum(axis=1)


def log_attacks(trace: Trace, rec: rr.RecordingStream) -> None:
    origins, vectors, colors, lengths = attack_arrows(trace)
    cols = rr.Arrows2D.columns(origins=origins, vectors=vectors, colors=colors,
                               radii=np.full(len(origins), ARROW_RADIUS, np.float32)).partition(lengths)
    rec.send_columns(ATTACKS, indexes=_steps(len(lengths)), columns=cols)


def role_source(trace: Trace) -> str:
    return "role" if trace.role.shape[-1] > 0 else "embedding"


def log_role_embedding(trace: Trace, rec: rr.RecordingStream) -> np.ndarray:
    """roles/embedding: 2-D PCA (fitted once over the living agents of the episode) of z_i^t
    (the embedding e_i^t when the checkpoint has no role encoder). T rows, living agents only.
    Returns the explained-variance ratio of the two axes."""
    T, N = trace.n_steps, trace.n_agents
    x = trace.role if role_source(trace) == "role" else trace.embedding
    alive = trace.unit_alive[:T, :N].astype(bool)
    pts, ratio = pca_2d(x, alive)
    pts[..., 1] = -pts[..., 1]          # y up, like the map
    colors = cluster_colors(trace.cluster_step)
    agent = np.broadcast_to(np.arange(N), (T, N))
    labels = [f"agent {i} role {c}" if c >= 0 else f"agent {i}"
              for i, c in zip(agent[alive], trace.cluster_step[alive])]
    cols = rr.Points2D.columns(positions=pts[alive], colors=colors[alive], labels=labels,
                               radii=np.full(int(alive.sum()), EMBEDDING_RADIUS, np.float32)
                               ).partition(alive.sum(axis=1))
    rec.send_columns(ROLE_EMBEDDING, indexes=_steps(T), columns=cols)
    return ratio


def log_entity_attention(trace: Trace, rec: rr.RecordingStream) -> None:
    """attention/agent_<i>/entities: bar chart over the agent's entities (mean over heads);
    attention/agent_<i>/heads: tensor heads x entities; entity_names: which bar is which."""
    T = trace.n_steps
    att = trace.entity_attention            # [T, N, heads, E]
    names = trace.header["entity_names"]
    for i in range(trace.n_agents):
        rec.send_columns(agent_attention_path(i), indexes=_steps(T),
                         columns=[tensor_column(att[:, i].mean(axis=1), kind="bar")])
        rec.send_columns(agent_heads_path(i), indexes=_steps(T),
                         columns=[tensor_column(att[:, i], dim_names=["head", "entity"])])
        rec.log(agent_entity_names_path(i), rr.TextDocument(
            f"### Agent {i}: attention entities\n\n" + _md_table(
                [(str(j), n) for j, n in enumerate(names[i])], head=("bar", "entity")),
            media_type=rr.MediaType.MARKDOWN), static=True)


def log_mixer_attention(trace: Trace, rec: rr.RecordingStream) -> None:
    """attention/mixer: tensor agents x tokens (token 0 = env, then every unit)."""
    T = trace.n_steps
    rec.send_columns(MIXER_ATTENTION, indexes=_steps(T),
                     columns=[tensor_column(trace.mixer_attention, dim_names=["agent", "token"])])
    tokens = trace.header["mixer_token_names"]
    rec.log(MIXER_TOKENS, rr.TextDocument(
        "### Mixer attention tokens\n\n" + _md_table([(str(j), n) for j, n in enumerate(tokens)],
                                                     head=("token", "name")),
        media_type=rr.MediaType.MARKDOWN), static=True)


def log_q(trace: Trace, rec: rr.RecordingStream) -> None:
    """q/agent_<i>: Q of the chosen action, T rows (NaN while the agent is dead)."""
    T, N = trace.n_steps, trace.n_agents
    alive = trace.unit_alive[:T, :N].astype(bool)
    q = np.where(alive, trace.q_chosen, np.nan).astype(np.float64)
    for i in range(N):
        rec.log(agent_q_path(i), rr.SeriesLines(names=[f"agent {i}"]), static=True)
        rec.send_columns(agent_q_path(i), indexes=_steps(T), columns=rr.Scalars.columns(scalars=q[:, i]))


def log_episode_scalars(trace: Trace, rec: rr.RecordingStream) -> None:
    """episode/reward, q_tot, return (cumulative reward), cluster_quality and, when the trace
    knows its gamma, return_to_go (the discounted return Q_tot should match): T rows each."""
    T = trace.n_steps
    series = {REWARD: ("reward", trace.reward), Q_TOT: ("Q_tot", trace.q_tot),
              RETURN: ("return", np.cumsum(trace.reward)),
              CLUSTER_QUALITY: ("cluster silhouette", trace.cluster_quality)}
    to_go = trace.return_to_go()
    if to_go is not None:
        series[RETURN_TO_GO] = ("discounted return to go", to_go)
    for path, (name, values) in series.items():
        rec.log(path, rr.SeriesLines(names=[name]), static=True)
        rec.send_columns(path, indexes=_steps(T),
                         columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))


def episode_info_markdown(trace: Trace, pca_ratio=None) -> str:
    h = trace.header
    limit = (h.get("map") or {}).get("limit")
    outcome = "won" if h.get("won") else ("time-out" if limit and trace.n_steps >= limit else "lost")
    rows = [("task", f"{h['task']} ({h.get('task_kind', '?')})"),
            ("checkpoint", f"{h['checkpoint']} ({h.get('variant', '?')}, series {h.get('series', '?')})"),
            ("checkpoint path", str(h.get("checkpoint_path", "-"))),
            ("episode", f"{h['episode']} (seed {h['seed']}, epsilon {h.get('epsilon', 0)})"),
            ("outcome", outcome), ("won", str(bool(h["won"]))),
            ("return", f"{h['return']:.3f}"), ("steps", str(trace.n_steps)),
            ("agents / enemies", f"{h['n_agents']} / {h['n_enemies']}"),
            ("role clusters", f"k = {h.get('n_clusters')} per step on `{h.get('cluster_on', 'embedding')}`, "
                              f"matched step to step")]
    if pca_ratio is not None:
        rows.append(("roles/embedding", f"PCA of `{role_source(trace)}`, explained variance "
                                        f"{pca_ratio[0]:.2f} + {pca_ratio[1]:.2f}"))
    if h.get("task_weights"):
        ws = ", ".join(f"{k} {v:.2f}" for k, v in sorted(h["task_weights"].items(), key=lambda kv: -kv[1]))
        rows.append(("task weights", ws))
    if trace.path is not None:
        rows.append(("trace file", str(trace.path)))
    k = int(h.get("n_clusters") or 0) or len(PALETTE)
    legend = ", ".join(f"role {c} = {PALETTE_NAMES[c % len(PALETTE)]}" for c in range(min(k, 16)))
    return (f"## {h['checkpoint']} on {h['task']}, episode {h['episode']}\n\n"
            + _md_table(rows, head=("", "")) + f"\n\n**Colours**: {legend}; enemies red; heals green.\n")


def log_episode_info(trace: Trace, rec: rr.RecordingStream, pca_ratio=None) -> None:
    rec.log(INFO, rr.TextDocument(episode_info_markdown(trace, pca_ratio), media_type=rr.MediaType.MARKDOWN),
            static=True)


def recording_id(trace: Trace) -> str:
    h = trace.header
    return f"{h['checkpoint']}-{h['task']}-s{h['seed']}-ep{int(h['episode']):03d}"


def recording_name(trace: Trace) -> str:
    h = trace.header
    return f"{h['checkpoint']} {h['task']} seed {h['seed']} episode {h['episode']}"


def log_trace(trace: Trace, rec: rr.RecordingStream, blueprint: bool = True, make_active: bool = True) -> None:
    """Log one whole episode column-wise into rec (blueprint first, so the viewer opens laid out)."""
    if blueprint:
        log_blueprint(trace, rec, make_active=make_active)
    rec.send_recording_name(recording_name(trace))
    log_units(trace, rec)
    log_attacks(trace, rec)
    ratio = log_role_embedding(trace, rec)
    log_entity_attention(trace, rec)
    log_mixer_attention(trace, rec)
    log_q(trace, rec)
    log_episode_scalars(trace, rec)
    log_episode_info(trace, rec, ratio)


# --------------------------------------------------------------------------- sinks

class RerunSinkError(RuntimeError):
    pass


def find_rerun_binary() -> str | None:
    """The `rerun` viewer binary: the one rerun-sdk ships (rerun_cli/rerun), else `rerun` on PATH.
    The packaged binary comes first: the `rerun` on a venv's PATH is a Python launcher that
    starts the binary as a child, so stopping the launcher would leave the viewer running."""
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).with_name("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def merge_rrd(parts: list[Path], out: Path) -> None:
    """Several single-recording .rrd files -> one .rrd holding them all (as separate recordings)."""
    exe = find_rerun_binary()
    if exe is None:
        raise RerunSinkError("cannot merge the episode recordings: no `rerun` binary (pip install rerun-sdk)")
    tmp = out.with_name(out.name + ".merging")
    res = subprocess.run([exe, "rrd", "merge", *map(str, parts), "-o", str(tmp)], capture_output=True, text=True)
    if res.returncode != 0 or not tmp.exists():
        raise RerunSinkError(f"rerun rrd merge failed ({res.returncode}): {res.stderr.strip()[-500:]}")
    tmp.replace(out)


class RerunSink:
    """Callable sink: each finished trace becomes one Rerun recording, sent to a file and/or a
    viewer. With several episodes and a file, each episode is written to a part file as it
    ends and the parts are merged into the .rrd on close()."""

    def __init__(self, rrd: str | None = None, connect: str | None = None, spawn: bool = False,
                 application_id: str = APPLICATION_ID, spawn_port: int = 9876):
        if not (rrd or connect or spawn):
            raise ValueError("make_rerun_sink: give rrd=FILE, connect=URL or spawn=True")
        self.rrd = Path(rrd) if rrd else None
        self.application_id = application_id
        self.urls: list[str] = []
        if connect:
            url = str(connect)
            if url.isdigit():
                url = f"rerun+http://127.0.0.1:{url}/proxy"
            self.urls.append(url)
        if spawn:
            exe = find_rerun_binary()
            if exe is None:
                raise RerunSinkError("--spawn needs the Rerun viewer binary `rerun`, which was not found on PATH "
                                     "or in the rerun-sdk package; install it with `pip install rerun-sdk` or "
                                     "write a file with --rrd and open it later")
            rr.spawn(port=spawn_port, connect=False, executable_path=exe, hide_welcome_screen=True,
                     recording=rr.RecordingStream(application_id))   # the stream only gates "enabled"
            spawned = f"rerun+http://127.0.0.1:{spawn_port}/proxy"
            if spawned not in self.urls:
                self.urls.append(spawned)
        self.parts: list[Path] = []
        self._parts_dir: Path | None = None
        self.n_sent = 0
        self.closed = False
        if self.rrd is not None:
            self.rrd.parent.mkdir(parents=True, exist_ok=True)
            self._parts_dir = Path(tempfile.mkdtemp(prefix=f".{self.rrd.name}.", dir=self.rrd.parent))

    def __call__(self, trace: Trace) -> None:
        if self.closed:
            raise RerunSinkError("this Rerun sink is closed")
        rec = rr.RecordingStream(self.application_id, recording_id=recording_id(trace), send_properties=True)
        sinks = [rr.GrpcSink(url) for url in self.urls]
        if self._parts_dir is not None:
            part = self._parts_dir / f"episode_{int(trace.header['episode']):03d}_{len(self.parts)}.rrd"
            sinks.append(rr.FileSink(str(part)))
            self.parts.append(part)
        rec.set_sinks(*sinks)
        try:
            # live viewers: activate the layout for the first episode only, so a layout the user
            # changed is not reset by every later episode
            log_trace(trace, rec, blueprint=True, make_active=self.n_sent == 0)
            rec.flush()
        finally:
            rec.disconnect()
        self.n_sent += 1

    def close(self) -> None:
        """Finish the .rrd: one episode is moved into place, several are merged into one file
        (`rerun rrd merge`, each episode stays its own recording). Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self.rrd is None or self._parts_dir is None:
            return
        if len(self.parts) == 1:
            self.parts[0].replace(self.rrd)
        elif len(self.parts) > 1:
            try:
                merge_rrd(self.parts, self.rrd)
            except RerunSinkError as e:
                raise RerunSinkError(f"{e}; the episodes are kept as separate files in {self._parts_dir}") from None
        shutil.rmtree(self._parts_dir, ignore_errors=True)


def make_rerun_sink(rrd: str | None = None, connect: str | None = None, spawn: bool = False,
                    application_id: str = APPLICATION_ID, spawn_port: int = 9876
                    ) -> tuple[Callable[[Trace], None], Callable[[], None]]:
    """(sink, close) for replay_checkpoint(..., sinks=[sink]); call close() when the replay ends.

    rrd: write FILE.rrd (all episodes of the replay, one recording each; complete after close()).
    connect: stream to a running viewer, e.g. "rerun+http://127.0.0.1:9876/proxy" (or a port).
    spawn: start a local viewer (the `rerun` binary of rerun-sdk) on spawn_port and stream to it.
    Several may be combined (e.g. a file and a live viewer)."""
    sink = RerunSink(rrd=rrd, connect=connect, spawn=spawn, application_id=application_id, spawn_port=spawn_port)
    return sink, sink.close
