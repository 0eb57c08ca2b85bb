"""The role space: which vector is clustered and shown, and how well its clusters separate.

A trace holds two per-agent vectors: e (`embedding`, the agent network's embedding, which
training's k-means clusters to pick the contrastive loss's positive pairs) and z (`role`, the
role encoder's output z = f(e), the vector the dashboard and Rerun project and the paper's
Figure 3 shows). The header's `cluster_on` says which one `cluster_step` was computed on.
numpy only.
"""

from __future__ import annotations

import numpy as np

CLUSTER_SPACES = ("role", "embedding")  # trace arrays: role = z [T, N, R], embedding = e [T, N, H]
SPACE_SYMBOL = {"role": "z", "embedding": "e"}


def default_cluster_on(role_width: int) -> str:
    """z when the checkpoint has a role encoder (R > 0), else e."""
    return "role" if role_width > 0 else "embedding"


def check_cluster_on(on: str, role_width: int, where: str = "trace") -> str:
    """`on` if it can be clustered for a role width R; a one-line ValueError otherwise."""
    if on not in CLUSTER_SPACES:
        raise ValueError(f"{where}: cluster_on {on!r} is not one of {', '.join(CLUSTER_SPACES)}")
    if on == "role" and role_width == 0:
        raise ValueError(
            f"{where}: cannot cluster on role (z): the checkpoint has no role encoder (role width 0); use embedding"
        )
    return on


def cluster_on_of(header: dict) -> str:
    """What a trace's cluster_step was computed on (a trace without the field: e)."""
    on = header.get("cluster_on")
    return on if on in CLUSTER_SPACES else "embedding"


def shown_space(arrays: dict) -> str:
    """The vector the views project: z, or e when the checkpoint has no role encoder."""
    return "role" if arrays["role"].shape[-1] > 0 else "embedding"


def caption(cluster_on: str, k: int, projection: str, shown: str) -> str:
    """'colour: k-means k=3 on z, per step; position: t-SNE of z'."""
    return (
        f"colour: k-means k={k} on {SPACE_SYMBOL.get(cluster_on, cluster_on)}, per step; "
        f"position: {projection} of {SPACE_SYMBOL.get(shown, shown)}"
    )


def silhouette(points: np.ndarray, labels: np.ndarray) -> float:
    """Mean silhouette coefficient (NaN unless 2 <= clusters < points); small sets, exact."""
    n, ids = len(points), np.unique(labels)
    if not 2 <= len(ids) < n:
        return float("nan")
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    same = labels[:, None] == labels[None, :]
    size = same.sum(1)
    a = np.where(size > 1, (d * same).sum(1) / np.maximum(size - 1, 1), 0.0)
    b = np.full(n, np.inf)
    for c in ids:
        in_c = labels == c
        b = np.where(~in_c, np.minimum(b, d[:, in_c].mean(1)), b)
    s = np.where(size > 1, (b - a) / np.maximum(np.maximum(a, b), 1e-12), 0.0)
    return float(s.mean())


def step_silhouettes(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """points [T, N, D], labels [T, N] (-1 dead) -> silhouette of each step's labels [T] (NaN
    where undefined: fewer than 2 clusters, or as many clusters as living agents)."""
    out = np.full(labels.shape[0], np.nan)
    for t in range(labels.shape[0]):
        m = labels[t] >= 0
        if m.sum() > 2:
            out[t] = silhouette(points[t, m].astype(np.float64), labels[t, m])
    return out


def mean_silhouette(points: np.ndarray, labels: np.ndarray) -> float:
    """Mean over the steps where it is defined (NaN if none)."""
    s = step_silhouettes(points, labels)
    return float(np.nanmean(s)) if np.isfinite(s).any() else float("nan")


def pca_plane(points: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """points [T, N, D] -> [T, N, 2]: one PCA (SVD, sign fixed: largest |loading| positive) fitted
    on the living agents of all steps, as the Rerun role view draws it."""
    T, N, D = points.shape
    flat = points.reshape(-1, D).astype(np.float64)
    fit = flat[alive.reshape(-1)] if alive.any() else flat
    if fit.shape[0] == 0 or D == 0:
        return np.zeros((T, N, 2))
    mean = fit.mean(0)
    _, _, vt = np.linalg.svd(fit - mean, full_matrices=False)
    vt = vt[:2]
    sign = np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(1)])
    vt = vt * np.where(sign == 0, 1, sign)[:, None]
    out = (flat - mean) @ vt.T
    if out.shape[1] < 2:
        out = np.concatenate([out, np.zeros((out.shape[0], 2 - out.shape[1]))], 1)
    return out.reshape(T, N, 2)
