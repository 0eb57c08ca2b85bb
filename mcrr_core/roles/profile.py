"""Role profiles: what the agents of each role cluster do, per recording and window.

    rr = profile_recording(trace)                        # whole episode, the trace's cluster_step
    rr = profile_recording(trace, window="late")         # last third; or (start, stop) steps
    rr = profile_recording(trace, labels=my_labels)      # [T, N] labels of your own (-1 dead)
    for w in sliding_profiles(trace, width=20): ...      # a sliding window of 20 steps

A profile averages over the cluster's *living agent-steps* in the window (an agent at step t
whose label is c >= 0). Its fields (features.py says how each per-step number is made):

    share          the cluster's living agent-steps / all living agent-steps of the window
    unit_types     {unit type: share of the cluster's agent-steps}
    actions        {action kind: share of the cluster's agent-steps} (ACTION_KINDS, sums to 1)
    focus_fire     share of its attack steps (with a recorded target) on one of the team's
                   most-attacked targets of that step
    targets        {enemy unit type: share of its attack steps with a recorded target}
    heal_targets   {ally unit type: share of its heal steps with a recorded target}
    hp             mean (health + shield) fraction
    dist_enemy     mean distance to the nearest living enemy
    dist_centroid  mean distance to the living allies' centroid
    front_share    share of agent-steps closer to the enemy centroid than the team's median ally
    retreat        share of its move steps that point away from the nearest enemy
    q_chosen       mean Q of the chosen action;  q_margin: mean of (that Q - mean legal Q)
    dwell_steps    mean length of an agent's runs in the cluster (consecutive steps before it
                   leaves, dies, or the window ends)
    n_agent_steps  the count behind share
    name           naming.role_name of these numbers, made distinct within the recording
                   (naming.distinct_names)

The recording's `transitions` [K, K]: row c = where the agents of cluster c are one step later
(both steps in the window, the agent alive at both), as shares of that row (a row without any
such step is zeros); `transition_counts` holds the counts. `centroids` [K, D]: the mean of the
clustered vector (header cluster_on: z or e) per cluster, for matching (NaN for an empty one).
A mean over no agent-step is NaN (None in JSON).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .features import ACTION_KINDS, ATTACK, HEAL, StepFeatures, step_features
from .naming import distinct_names, name_quantities, role_name
from .space import cluster_on_of

WINDOWS = ("all", "early", "middle", "late")


@dataclass
class RoleProfile:
    cluster: int
    name: str
    share: float
    unit_types: dict
    actions: dict
    focus_fire: float
    targets: dict
    heal_targets: dict
    hp: float
    dist_enemy: float
    dist_centroid: float
    front_share: float
    retreat: float
    q_chosen: float
    q_margin: float
    dwell_steps: float
    n_agent_steps: int

    def as_dict(self) -> dict:
        """JSON-ready (NaN -> None), keys in the order of the fields."""
        return {k: _json_value(v) for k, v in self.__dict__.items()}


@dataclass
class RecordingRoles:
    recording: str
    clusters: list
    transitions: np.ndarray  # [K, K] row shares
    transition_counts: np.ndarray  # [K, K] counts
    window: tuple  # (start, stop) steps, stop exclusive
    window_name: str  # "all" | "early" | "middle" | "late" | "steps a-b"
    k: int
    cluster_on: str  # "role" (z) | "embedding" (e) | "labels" (given labels)
    centroids: np.ndarray  # [K, D] in the clustered space (NaN rows: empty clusters)
    checkpoint: str = ""
    checkpoint_path: str = ""
    task: str = ""
    task_kind: str = ""
    n_steps: int = 0
    header: dict = field(default_factory=dict, repr=False)

    def cluster(self, c: int) -> RoleProfile:
        return self.clusters[c]

    def as_dicts(self) -> list[dict]:
        """One JSON-ready dict per cluster, with the recording and window."""
        return [
            dict(
                recording=self.recording,
                window=self.window_name,
                steps=list(self.window),
                cluster_on=self.cluster_on,
                task=self.task,
                checkpoint=self.checkpoint,
                **p.as_dict(),
            )
            for p in self.clusters
        ]


def _json_value(v):
    if isinstance(v, dict):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else round(float(v), 6)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def recording_id(header: dict) -> str:
    return f"{header.get('checkpoint', '?')}/{header.get('task', '?')}/s{header.get('seed', '?')}/ep{header.get('episode', '?')}"


def window_bounds(T: int, window) -> tuple[tuple[int, int], str]:
    """((start, stop), name) of a window over T steps. Thirds: [0, T//3), [T//3, 2T//3), [2T//3, T)
    (Figure 3's stages); a (start, stop) pair is clipped to [0, T]."""
    thirds = {"early": (0, T // 3), "middle": (T // 3, (2 * T) // 3), "late": ((2 * T) // 3, T), "all": (0, T)}
    if isinstance(window, str):
        if window in thirds:
            return thirds[window], window
        raise ValueError(f"window {window!r}: expected one of {', '.join(WINDOWS)} or a (start, stop) pair")
    try:
        a, b = (int(x) for x in window)
    except (TypeError, ValueError):
        raise ValueError(f"window {window!r}: expected one of {', '.join(WINDOWS)} or a (start, stop) pair") from None
    a, b = max(0, min(a, T)), max(0, min(b, T))
    b = max(a, b)
    return (a, b), f"steps {a}-{max(a, b - 1)}"


def parse_window(text: str):
    """CLI form: all | early | middle | late | START:STOP."""
    if text in WINDOWS:
        return text
    a, sep, b = text.partition(":")
    if sep and a.strip().lstrip("-").isdigit() and b.strip().lstrip("-").isdigit():
        return int(a), int(b)
    raise ValueError(f"--window {text!r}: expected all, early, middle, late or START:STOP")


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def _shares(names: list, idx: np.ndarray) -> dict:
    """{name: share} over the selected entries idx (indices into names), names sorted by share."""
    if idx.size == 0:
        return {}
    vals, counts = np.unique(np.asarray(names, dtype=object)[idx], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    return {str(vals[j]): float(counts[j] / idx.size) for j in order}


def run_lengths(labels: np.ndarray, k: int) -> list[list[int]]:
    """labels [T, N] (-1 none) -> per cluster, the lengths of every agent's runs in it."""
    out = [[] for _ in range(k)]
    T, N = labels.shape
    for i in range(N):
        col = labels[:, i]
        t = 0
        while t < T:
            c = col[t]
            s = t
            while t < T and col[t] == c:
                t += 1
            if c >= 0:
                out[int(c)].append(t - s)
    return out


def _profile_clusters(f: StepFeatures, labels: np.ndarray, k: int) -> list[RoleProfile]:
    T, N = labels.shape
    living = labels >= 0
    total = int(living.sum())
    runs = run_lengths(labels, k)
    agent_type = np.array(f.agent_type, dtype=object)
    out = []
    for c in range(k):
        m = labels == c
        n = int(m.sum())
        kinds = f.kind[m]
        actions = {name: (float((kinds == j).sum() / n) if n else 0.0) for j, name in enumerate(ACTION_KINDS)}
        att = m & (f.kind == ATTACK) & (f.target >= 0)
        heal = m & (f.kind == HEAL) & (f.target >= 0)
        types_idx = np.broadcast_to(np.arange(N)[None, :], (T, N))[m]
        profile = dict(
            share=float(n / total) if total else 0.0,
            unit_types=_shares(list(agent_type), types_idx),
            actions=actions,
            focus_fire=float(f.focus[att].mean()) if att.any() else float("nan"),
            targets=_shares(f.enemy_type, f.target[att]),
            heal_targets=_shares(f.enemy_type, f.target[heal]),
            hp=_mean(f.hp[m]),
            dist_enemy=_mean(f.dist_enemy[m]),
            dist_centroid=_mean(f.dist_centroid[m]),
            front_share=_mean(f.front[m]),
            retreat=_mean(f.retreat[m]),
            q_chosen=_mean(f.q_chosen[m]),
            q_margin=_mean(f.q_margin[m]),
            dwell_steps=float(np.mean(runs[c])) if runs[c] else float("nan"),
            n_agent_steps=n,
        )
        name = role_name(profile["share"], actions, profile["focus_fire"], profile["retreat"], profile["front_share"])
        out.append(RoleProfile(cluster=c, name=name, **profile))
    quantities = [name_quantities(p.actions, p.focus_fire, p.retreat, p.front_share) for p in out]
    for p, name in zip(out, distinct_names([p.name for p in out], quantities)):
        p.name = name
    return out


def transition_matrix(labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """labels [T, N] -> (row shares [K, K], counts [K, K]) of label(t) -> label(t+1), both >= 0."""
    counts = np.zeros((k, k), np.int64)
    if labels.shape[0] > 1:
        a, b = labels[:-1].ravel(), labels[1:].ravel()
        ok = (a >= 0) & (b >= 0)
        np.add.at(counts, (a[ok], b[ok]), 1)
    rows = counts.sum(1, keepdims=True)
    return np.where(rows > 0, counts / np.maximum(rows, 1), 0.0), counts


def _labels_of(trace, labels) -> tuple[np.ndarray, str]:
    a = trace.arrays
    T, N = a["action"].shape
    if labels is None:
        lab, on = a["cluster_step"], cluster_on_of(trace.header)
    else:
        lab, on = np.asarray(labels), "labels"
        if lab.shape != (T, N):
            raise ValueError(f"labels: expected shape [{T}, {N}] (steps, agents), got {list(lab.shape)}")
    lab = lab.astype(np.int64)
    alive = a["unit_alive"][:T, :N].astype(bool)
    return np.where(alive, lab, -1), on


def _centroids(trace, labels: np.ndarray, on: str, k: int) -> np.ndarray:
    key = on if on in ("role", "embedding") else ("role" if trace.arrays["role"].shape[-1] else "embedding")
    pts = trace.arrays[key].astype(np.float64)  # [T, N, D]
    out = np.full((k, pts.shape[-1]), np.nan)
    for c in range(k):
        m = labels == c
        if m.any():
            out[c] = pts[m].mean(0)
    return out


class _Prepared:
    """A trace's per-step features and labels, computed once for several windows."""

    def __init__(self, trace, labels=None, k: int | None = None):
        self.trace = trace
        self.features = step_features(trace.header, trace.arrays)
        self.labels, self.on = _labels_of(trace, labels)
        self.k = int(k or max(int(trace.header.get("n_clusters") or 0), int(self.labels.max(initial=-1)) + 1, 1))
        self.T = self.labels.shape[0]

    def window(self, window) -> RecordingRoles:
        (a, b), name = window_bounds(self.T, window)
        f = self.features
        sl = StepFeatures(
            **{
                k: (v[a:b] if isinstance(v, np.ndarray) and v.ndim == 2 and v.shape[0] == self.T else v)
                for k, v in f.__dict__.items()
            }
        )
        lab = self.labels[a:b]
        trans, counts = transition_matrix(lab, self.k)
        h = self.trace.header
        return RecordingRoles(
            recording=recording_id(h),
            clusters=_profile_clusters(sl, lab, self.k),
            transitions=trans,
            transition_counts=counts,
            window=(a, b),
            window_name=name,
            k=self.k,
            cluster_on=self.on,
            centroids=_centroids(_Sliced(self.trace, a, b), lab, self.on, self.k),
            checkpoint=str(h.get("checkpoint", "")),
            checkpoint_path=str(h.get("checkpoint_path", "")),
            task=str(h.get("task", "")),
            task_kind=str(h.get("task_kind", "")),
            n_steps=self.T,
            header=h,
        )


class _Sliced:
    def __init__(self, trace, a, b):
        self.arrays = {k: trace.arrays[k][a:b] for k in ("role", "embedding")}


def profile_recording(trace, window="all", labels=None, k: int | None = None) -> RecordingRoles:
    """Role profiles of one trace (mcrr_core.replay.trace.Trace) over a window.

    window: "all" | "early" | "middle" | "late" | (start, stop) steps (stop exclusive).
    labels: optional [T, N] int cluster labels (-1 dead) to profile instead of cluster_step.
    k: number of clusters (default: the header's n_clusters, or more if labels use more)."""
    return _Prepared(trace, labels, k).window(window)


def profile_windows(trace, windows=WINDOWS, labels=None, k: int | None = None) -> list[RecordingRoles]:
    """Several windows of one trace, its per-step features computed once."""
    prep = _Prepared(trace, labels, k)
    return [prep.window(w) for w in windows]


def sliding_windows(T: int, width: int, stride: int | None = None) -> list[tuple[int, int]]:
    """[(start, start + width), ...] covering T steps; the last window ends at T."""
    if width < 1:
        raise ValueError(f"sliding window width {width}: expected at least 1 step")
    stride = max(1, int(stride or width))
    if T <= width:
        return [(0, T)]
    starts = list(range(0, T - width + 1, stride))
    if starts[-1] + width < T:
        starts.append(T - width)
    return [(s, s + width) for s in starts]


def sliding_profiles(
    trace, width: int, stride: int | None = None, labels=None, k: int | None = None
) -> list[RecordingRoles]:
    """Profiles over a sliding window of `width` steps (moved by `stride`, default `width`)."""
    prep = _Prepared(trace, labels, k)
    return [prep.window(w) for w in sliding_windows(prep.T, width, stride)]


def transfer_weights(trace_or_header) -> dict | None:
    """An unseen task's weights over the source tasks (the checkpoint's task representations,
    recorded in the trace header by the replay), or None for a source task / older trace."""
    h = trace_or_header.header if hasattr(trace_or_header, "header") else trace_or_header
    w = h.get("task_weights")
    if not isinstance(w, dict) or not w:
        return None
    return {str(k): float(v) for k, v in w.items()}
