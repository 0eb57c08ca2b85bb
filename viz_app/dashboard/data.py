"""What the dashboard reads: recordings under one root, resolved safely, loaded once per mtime.

A recording is addressed in the page by its *id*: the trace's path relative to the recordings
root, in POSIX form (`mcrr-mmm-MMM-s0/episode_000.trace.safetensors`). Every id that comes back
from the browser goes through `resolve_id`, which refuses anything that is not a trace file
inside the root (absolute paths, `..`, symlinks leading out) and any id that is not the
canonical one of a trace the current listing holds (server_guard.check_id).

`load_view(path)` returns a `RecordingView`: the trace plus the per-step arrays the figures
need (points to project, mean-over-heads attention, hover texts), computed once and kept in a
small LRU keyed by (path, mtime, size), so a re-written (live) trace is re-read automatically
and a step change only indexes arrays.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mcrr_core.env.layout import UNIT_TYPES
from mcrr_core.replay.trace import TRACE_SUFFIX, TraceError, list_traces, load_trace
from mcrr_core.roles.features import step_features
from mcrr_core.roles.space import SPACE_SYMBOL, cluster_on_of
from mcrr_core.roles.space import caption as space_caption

from . import role_labels
from .server_guard import UnsafePath, check_id, short

__all__ = [
    "UnsafePath",
    "resolve_id",
    "file_stamp",
    "RecordingRow",
    "scan_recordings",
    "RecordingView",
    "load_view",
    "clear_cache",
]


def resolve_id(root: str | Path, rid) -> Path:
    """The trace file `rid` names, or UnsafePath. Only files under `root` are ever returned."""
    check_id(root, rid)
    base = Path(root).resolve()
    path = (base / rid).resolve()
    if not path.is_relative_to(base):
        raise UnsafePath(f"refused recording id {short(rid)}: outside the recordings root")
    if not path.name.endswith(TRACE_SUFFIX):
        raise UnsafePath(f"refused recording id {short(rid)}: not a {TRACE_SUFFIX} file")
    if not path.is_file():
        raise UnsafePath(f"recording {short(rid)} no longer exists")
    return path


def file_stamp(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_mtime_ns, st.st_size


# ------------------------------------------------------------------ the browser's listing
@dataclass
class RecordingRow:
    id: str
    checkpoint: str = ""
    task: str = ""
    task_kind: str = ""
    series: str = ""
    seed: int | None = None
    episode: int | None = None
    won: bool | None = None
    length: int | None = None
    ret: float | None = None
    status: str = "error"
    rules: str = "-"  # simulator rules the episode was played under ("-": the defaults)
    mtime_ns: int = 0
    error: str | None = None

    @property
    def label(self) -> str:
        if self.error:
            return self.id
        return f"{self.checkpoint} · {self.task} · s{self.seed} · ep{self.episode}"


def scan_recordings(root: str | Path) -> list[RecordingRow]:
    """Every trace under root, from headers only (cheap); damaged files carry their error."""
    base = Path(root).resolve()
    rows = []
    if not base.is_dir():
        return rows
    for info in list_traces(base):
        try:
            real = info.path.resolve()
            if not real.is_relative_to(base):
                continue  # a symlink leading out of the root is not served
            rid = info.path.relative_to(base).as_posix()
        except (OSError, ValueError):
            continue
        mtime_ns = int(info.mtime * 1e9)
        try:
            mtime_ns = info.path.stat().st_mtime_ns
        except OSError:
            pass
        if info.error or info.header is None:
            msg = info.error or "unreadable"
            rows.append(RecordingRow(id=rid, error=msg.replace(str(base) + os.sep, ""), mtime_ns=mtime_ns))
            continue
        h = info.header
        try:
            rows.append(
                RecordingRow(
                    id=rid,
                    checkpoint=str(h.get("checkpoint", "")),
                    task=str(h.get("task", "")),
                    task_kind=str(h.get("task_kind", "")),
                    series=str(h.get("series", "")),
                    seed=h.get("seed"),
                    episode=h.get("episode"),
                    won=h.get("won"),
                    length=int(h.get("n_steps", 0)),
                    ret=_float_or_none(h.get("return")),
                    status=str(h.get("status", "?")),
                    rules=str((h.get("map") or {}).get("rules", "-")),
                    mtime_ns=mtime_ns,
                )
            )
        except (TypeError, ValueError) as e:
            rows.append(RecordingRow(id=rid, error=f"{rid}: bad header ({e})", mtime_ns=mtime_ns))
    return rows


def _float_or_none(x):
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


# ------------------------------------------------------------------ one loaded recording
@dataclass
class RecordingView:
    """A trace with the arrays the figures index per step (shapes in brackets)."""

    path: Path
    stamp: tuple[int, int]
    header: dict
    T: int
    N: int
    M: int
    points: np.ndarray  # [T, N, D] what is projected: role z, or embedding e when R = 0
    points_kind: str  # "role" or "embedding"
    cluster: np.ndarray  # [T, N] cluster_step (-1 dead)
    agent_alive: np.ndarray  # [T, N] bool
    unit_type: np.ndarray  # [U] index into UNIT_TYPES
    unit_team: np.ndarray  # [U]
    unit_labels: list  # [U] "ally3 marine"
    type_names: list  # [U] "marine"
    pos: np.ndarray  # [T+1, U, 2]
    hp_frac: np.ndarray  # [T+1, U] (health + shield) / max
    hp: np.ndarray  # [T+1, U]
    hp_max: np.ndarray  # [U]
    alive: np.ndarray  # [T+1, U] bool
    target: np.ndarray  # [T+1, U]
    ent_att_mean: np.ndarray  # [T, N, E] entity attention, mean over heads
    ent_att: np.ndarray  # [T, N, heads, E]
    ent_unit: np.ndarray  # [N, E] unit index of each entity
    mixer_att: np.ndarray  # [T, N, X]
    entity_names: list  # [N][E]
    mixer_names: list  # [X]
    quality: np.ndarray  # [T]
    reward: np.ndarray  # [T]
    q_tot: np.ndarray  # [T]
    return_to_go: np.ndarray | None  # [T] discounted return from each step (None: trace without gamma)
    hover: np.ndarray  # [T, N] str: agent, unit type, step, cluster, action, target, Q
    action_text: np.ndarray  # [T, N] str: "attack → enemy 2 (marine) · Q 1.23"
    map_extent: tuple  # (x0, x1, y0, y1) over the whole episode, padded
    n_clusters: int
    role_names: list = field(default_factory=list)  # [n_clusters] profile names (role_labels.py)

    def role_label(self, c: int) -> str:
        """Legend entry of cluster c: "2 back-line healer" ("dead" for -1)."""
        return role_labels.role_label(self.role_names, int(c))

    def role_text(self, c: int) -> str:
        """Hover line of cluster c: "role 2 · back-line healer"."""
        return role_labels.role_text(self.role_names, int(c))

    @property
    def n_heads(self) -> int:
        return int(self.ent_att.shape[2])

    @property
    def running(self) -> bool:
        return self.header.get("status") == "running"

    @property
    def task(self) -> str:
        return str(self.header.get("task", "?"))

    @property
    def checkpoint(self) -> str:
        return str(self.header.get("checkpoint", "?"))

    @property
    def label(self) -> str:
        h = self.header
        return f"{h.get('checkpoint')} · {h.get('task')} · s{h.get('seed')} · ep{h.get('episode')}"

    def agent_label(self, i: int) -> str:
        """The one name of a unit in every view: the runner's "ally 3 (marine)"."""
        return self.unit_labels[i]

    def death_step(self, i: int) -> int | None:
        """First step at which agent i is dead (None: alive to the end)."""
        dead = np.nonzero(~self.agent_alive[:, i])[0]
        return int(dead[0]) if len(dead) else None

    def first_alive_agent(self, step: int) -> int:
        alive = np.nonzero(self.agent_alive[min(max(int(step), 0), max(self.T - 1, 0))])[0] if self.T else []
        return int(alive[0]) if len(alive) else 0

    @property
    def cluster_symbol(self) -> str:
        """z or e: the vector `cluster` was computed on (header cluster_on)."""
        return SPACE_SYMBOL[cluster_on_of(self.header)]

    def cluster_caption(self, projection: str = "") -> str:
        """'colour: k-means k=3 on z, per step; position: PCA of z' (without a projection: the colour part)."""
        text = space_caption(cluster_on_of(self.header), self.n_clusters, projection or "-", self.points_kind)
        return text if projection else text.split(";")[0]


def _build_view(path: Path, stamp) -> RecordingView:
    tr = load_trace(path)
    h, a = tr.header, tr.arrays
    T, N, M = int(h["n_steps"]), int(h["n_agents"]), int(h["n_enemies"])
    U = N + M
    role = a["role"]
    if role.shape[-1] > 0:
        points, kind = role, "role"
    else:
        points, kind = a["embedding"], "embedding"
    utype = a["unit_type"]
    vocab = h.get("unit_type_names") if isinstance(h.get("unit_type_names"), list) else list(UNIT_TYPES)
    type_names = [str(vocab[t]) if 0 <= t < len(vocab) else f"type{t}" for t in utype]
    team = a["unit_team"]
    names = h.get("unit_names")
    if isinstance(names, list) and len(names) == U and len(set(map(str, names))) == U:
        labels = [str(n) for n in names]  # the runner's "ally 3 (marine)"
    else:
        labels, counts = [], [0, 0]
        for u in range(U):
            side = 0 if team[u] == 0 else 1
            labels.append(f"{'ally' if side == 0 else 'enemy'} {counts[side]} ({type_names[u]})")
            counts[side] += 1
    alive = a["unit_alive"].astype(bool)
    hp_max = a["unit_hp_max"]
    tot_max = hp_max + a["unit_shield_max"]
    hp_frac = np.where(tot_max[None] > 0, (a["unit_hp"] + a["unit_shield"]) / np.maximum(tot_max[None], 1e-6), 0.0)
    cluster = a["cluster_step"]
    agent_alive = alive[:T, :N]
    steps = np.arange(T)[:, None]
    acts = action_texts(h, a, labels)
    n_clusters = max(int(h.get("n_clusters") or 0), int(cluster.max(initial=-1)) + 1, 1)
    names = role_labels.recording_role_names(tr, n_clusters)
    hover = np.empty((T, N), dtype=object)
    for i in range(N):
        for t in range(T):
            lines = [f"<b>{labels[i]}</b>", f"step {t}", role_labels.role_text(names, int(cluster[t, i]))]
            hover[t, i] = "<br>".join(lines + [acts[t, i] if agent_alive[t, i] else "dead"])
    ent_unit = np.array(
        [[k for k in range(N) if k != i] + list(range(N, U)) for i in range(N)], dtype=np.int64
    ).reshape(N, N - 1 + M)
    del steps
    xy = a["unit_pos"][alive]  # where living units were over the episode: the map's zoom
    if len(xy) == 0:
        xy = a["unit_pos"].reshape(-1, 2)
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    pad = 0.06 * max(float((hi - lo).max()), 1.0) + 1.5
    map_extent = (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))
    return RecordingView(
        path=path,
        stamp=stamp,
        header=h,
        T=T,
        N=N,
        M=M,
        points=np.ascontiguousarray(points, dtype=np.float32),
        points_kind=kind,
        cluster=cluster,
        agent_alive=agent_alive,
        unit_type=utype,
        unit_team=team,
        unit_labels=labels,
        type_names=type_names,
        pos=a["unit_pos"],
        hp_frac=hp_frac.astype(np.float32),
        hp=a["unit_hp"],
        hp_max=hp_max,
        alive=alive,
        target=a["unit_target"],
        ent_att_mean=a["entity_attention"].mean(axis=2),
        ent_att=a["entity_attention"],
        ent_unit=ent_unit,
        mixer_att=a["mixer_attention"],
        entity_names=[list(map(str, n)) for n in h["entity_names"]],
        mixer_names=_mixer_names(h, 1 + N + M, labels),
        quality=a["cluster_quality"],
        reward=a["reward"],
        q_tot=a["q_tot"],
        return_to_go=tr.return_to_go(),
        hover=hover,
        action_text=acts,
        map_extent=map_extent,
        n_clusters=n_clusters,
        role_names=names,
    )


ACTION_WORDS = {
    "no_op": "no-op",
    "stop": "stop",
    "move_north": "move north",
    "move_south": "move south",
    "move_east": "move east",
    "move_west": "move west",
    "attack": "attack",
    "heal": "heal",
}


HOVER_ROLE_LINE = 2  # the line of a point's hover text that names its role (see _build_view)


def relabelled(view: RecordingView, cluster: np.ndarray, n_clusters: int, names: list) -> RecordingView:
    """A copy of `view` with its clusters renumbered (cluster [T, N], e.g. roles matched across
    recordings): cluster ids, role names and the role line of every hover text."""
    hover = view.hover.copy()
    for (t, i), text in np.ndenumerate(view.hover):
        lines = text.split("<br>")
        lines[HOVER_ROLE_LINE] = role_labels.role_text(names, int(cluster[t, i]))
        hover[t, i] = "<br>".join(lines)
    return replace(view, cluster=cluster, n_clusters=n_clusters, role_names=names, hover=hover)


def action_texts(header: dict, arrays: dict, unit_labels: list) -> np.ndarray:
    """[T, N] "action → target · Q q_chosen" for each agent-step (mcrr_core.roles' action kinds)."""
    from mcrr_core.roles.features import ACTION_KINDS

    f = step_features(header, arrays)
    T, N = f.kind.shape
    out = np.empty((T, N), dtype=object)
    q = arrays["q_chosen"]
    for t in range(T):
        for i in range(N):
            u = int(f.target[t, i])
            tgt = f" → {unit_labels[u]}" if 0 <= u < len(unit_labels) else ""
            out[t, i] = f"{ACTION_WORDS[ACTION_KINDS[int(f.kind[t, i])]]}{tgt} · Q {float(q[t, i]):.2f}"
    return out


def _mixer_names(header: dict, X: int, labels: list) -> list:
    names = header.get("mixer_token_names")
    if isinstance(names, list) and len(names) == X:
        return [str(n) for n in names]
    return ["state"] + labels[: X - 1]


_CACHE: OrderedDict[tuple, RecordingView] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 16


def load_view(path: Path) -> RecordingView:
    """The RecordingView of a trace file, from the LRU while its (mtime, size) is unchanged.

    Raises TraceError for a damaged or foreign file (one line naming it).
    """
    try:
        stamp = file_stamp(path)
    except OSError as e:
        raise TraceError(f"{path}: cannot read ({e.strerror})") from None
    key = (str(path), stamp)
    with _CACHE_LOCK:
        view = _CACHE.get(key)
        if view is not None:
            _CACHE.move_to_end(key)
            return view
    try:
        view = _build_view(path, stamp)
    except TraceError:
        raise
    except (KeyError, IndexError, ValueError, TypeError) as e:
        raise TraceError(f"{path}: inconsistent trace ({type(e).__name__}: {e})") from None
    with _CACHE_LOCK:
        for k in [k for k in _CACHE if k[0] == str(path)]:
            del _CACHE[k]  # an older version of the same file
        _CACHE[key] = view
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return view


def clear_cache() -> None:
    with _CACHE_LOCK:
        _CACHE.clear()
