"""k-means roles on a replayed episode, with labels that keep their meaning over time.

Which vector is clustered is the trace header's `cluster_on`: "role" (z, the role encoder's
output, the vector the dashboard and Rerun project) by default, "embedding" (e, what training's
k-means feeds the contrastive loss) for a checkpoint without a role encoder or when asked
(`mcrr replay --cluster-on embedding`). `cluster_trace` re-clusters a saved trace on either.

Per step: k-means (the checkpoint's K) over the living agents' vectors. Raw k-means label
ids are arbitrary, so each step's clusters are matched to the previous step's by the Hungarian
method on centroid distances; the first step's clusters are numbered by their lowest agent
index. A relabelled (permuted) k-means output therefore yields the same final labels, and a
colour names the same role through the episode. Also one clustering over the whole episode.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from sklearn.cluster import KMeans

from ..nets import kmeans_labels
from ..roles.space import check_cluster_on, default_cluster_on, silhouette  # noqa: F401 (re-exported)


def kmeans(points: np.ndarray, k: int, seed: int) -> np.ndarray:
    """Raw k-means labels [n] (k clipped to the number of distinct points)."""
    n_distinct = len(np.unique(points.round(6), axis=0))
    k = max(1, min(k, n_distinct))
    if k == 1:
        return np.zeros(len(points), np.int64)
    return KMeans(n_clusters=k, n_init=4, random_state=seed).fit(points).labels_.astype(np.int64)


def canonical_order(labels: np.ndarray) -> np.ndarray:
    """Renumber labels by first appearance (lowest row index first)."""
    out = np.empty_like(labels)
    mapping: dict[int, int] = {}
    for i, lab in enumerate(labels):
        mapping.setdefault(int(lab), len(mapping))
        out[i] = mapping[int(lab)]
    return out


def match_to_previous(
    labels: np.ndarray, points: np.ndarray, prev_centroids: dict[int, np.ndarray], k: int
) -> np.ndarray:
    """Map this step's cluster ids onto the previous step's by minimum total centroid distance.

    Clusters with no counterpart take the lowest unused ids. Returns labels in 0..k-1."""
    ids = sorted(set(int(x) for x in labels), key=lambda c: int(np.nonzero(labels == c)[0][0]))
    centroids = np.stack([points[labels == c].mean(0) for c in ids])
    prev_ids = sorted(prev_centroids)
    mapping: dict[int, int] = {}
    if prev_ids:
        prev = np.stack([prev_centroids[c] for c in prev_ids])
        cost = ((centroids[:, None, :] - prev[None, :, :]) ** 2).sum(-1)
        rows, cols = linear_sum_assignment(cost)
        mapping = {ids[r]: prev_ids[c] for r, c in zip(rows, cols)}
    free = [c for c in range(k) if c not in mapping.values()]
    for c in ids:
        if c not in mapping:
            mapping[c] = free.pop(0)
    return np.array([mapping[int(x)] for x in labels], np.int64)


def raw_step_labels(embedding: np.ndarray, alive: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """Unmatched k-means labels [T, N] (-1 dead), every step clustered separately in one call."""
    T, N, _ = embedding.shape
    mask = alive.astype(bool)
    out = np.full((T, N), -1, np.int64)
    if mask.any():
        group = torch.from_numpy(np.broadcast_to(np.arange(T)[:, None], (T, N))[mask].copy())
        pts = torch.from_numpy(np.ascontiguousarray(embedding[mask], dtype=np.float32))
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # tiny tensors: one thread is 4-8x faster on a busy machine
        try:
            out[mask] = kmeans_labels(pts, k, seed=seed, group=group).numpy()
        finally:
            torch.set_num_threads(threads)
    return out


def step_clusters(
    embedding: np.ndarray, alive: np.ndarray, k: int, seed: int = 0, raw: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """embedding [T, N, H], alive [T, N] bool -> (labels [T, N] (-1 dead), silhouette [T]).

    raw: unmatched k-means labels [T, N] to match (default: computed by raw_step_labels)."""
    T, N, _ = embedding.shape
    if raw is None:
        raw = raw_step_labels(embedding, alive, k, seed)
    labels = np.full((T, N), -1, np.int64)
    quality = np.full(T, np.nan, np.float32)
    prev: dict[int, np.ndarray] = {}
    for t in range(T):
        rows = np.nonzero(alive[t])[0]
        if len(rows) == 0:
            continue
        pts = embedding[t, rows].astype(np.float64)
        lab = match_to_previous(canonical_order(raw[t, rows]), pts, prev, k)
        labels[t, rows] = lab
        prev = {int(c): pts[lab == c].mean(0) for c in np.unique(lab)}
        quality[t] = silhouette(pts, lab)
    return labels, quality


def episode_clusters(embedding: np.ndarray, alive: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """One k-means over every (step, living agent) of the episode -> labels [T, N] (-1 dead)."""
    T, N, _ = embedding.shape
    labels = np.full((T, N), -1, np.int64)
    mask = alive.astype(bool)
    if mask.any():
        labels[mask] = canonical_order(kmeans(embedding[mask].astype(np.float64), k, seed))
    return labels


def cluster_trace(arrays: dict, on: str, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Re-cluster a trace's steps on `on` ("role" | "embedding") without a new replay:
    (cluster_step labels [T, N] int (-1 dead), silhouette per step [T] in that space), made the
    way the replay makes them (per-step k-means, matched step to step)."""
    check_cluster_on(on, arrays["role"].shape[-1])
    points = arrays[on]
    T, N = arrays["action"].shape
    alive = arrays["unit_alive"][:T, :N].astype(bool)
    if T == 0:
        return np.full((0, N), -1, np.int64), np.zeros(0, np.float32)
    return step_clusters(points.astype(np.float32), alive, k, seed)
