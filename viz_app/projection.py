"""The 2-D PCA of role embeddings, one for the Rerun role view and the dashboard's "pca" method.

``pca_2d(x [..., D], mask [...]) -> (points [..., 2], explained variance ratio [2])``: one PCA
fitted on the rows where mask is True (all rows without a mask), every row projected with it. The
points are in PCA units (not rescaled), centred on the fitted rows' mean. The sign of each
component is fixed (its largest loading positive), so the same data always gives the same picture.
D = 0 gives zeros; D = 1 gives a second axis of zeros.
"""

from __future__ import annotations

import contextlib

import numpy as np


def _one_blas_thread():
    """One BLAS thread: a multi-threaded decomposition of the small scatter matrix took ~0.2 s on
    a busy 2-core machine instead of ~1 ms."""
    try:
        from threadpoolctl import threadpool_limits

        return threadpool_limits(limits=1)
    except ImportError:  # pragma: no cover - scikit-learn depends on threadpoolctl
        return contextlib.nullcontext()


def pca_components(fit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean [D], components [2, D], explained variance ratio [2]) of the rows fit [P, D]."""
    P, D = fit.shape
    comps, ratio = np.zeros((2, D)), np.zeros(2)
    mean = fit.mean(axis=0) if P else np.zeros(D)
    if D == 0 or P == 0:
        return mean, comps, ratio
    centred = fit - mean
    with _one_blas_thread():
        evals, evecs = np.linalg.eigh(centred.T @ centred)  # D x D scatter matrix
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    n = min(2, D)
    comps[:n] = evecs[:, :n].T
    for j in range(n):
        if comps[j, np.argmax(np.abs(comps[j]))] < 0:
            comps[j] = -comps[j]
    if evals.sum() > 0:
        ratio[:n] = evals[:n] / evals.sum()
    return mean, comps, ratio


def pca_2d(x: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x [..., D] (mask [...] bool: the rows to fit on) -> (points [..., 2] f32, ratio [2] f32)."""
    x = np.asarray(x)
    lead, D = x.shape[:-1], x.shape[-1]
    flat = x.reshape(int(np.prod(lead)), D).astype(np.float64)
    fit = flat[np.asarray(mask, bool).reshape(-1)] if mask is not None else flat
    mean, comps, ratio = pca_components(fit)
    points = (flat - mean) @ comps.T if D else np.zeros((flat.shape[0], 2))
    return points.astype(np.float32).reshape(*lead, 2), ratio.astype(np.float32)
