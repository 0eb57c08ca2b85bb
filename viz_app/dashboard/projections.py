"""2-D projections of role embeddings: one fit over every step of the chosen recordings.

Fitting all steps (and all chosen recordings) at once keeps positions comparable over time and
across tasks. Methods: "pca" (SVD, milliseconds), "tsne" (scikit-learn, seconds), "umap"
(umap-learn, n_neighbors 15, fixed random_state; its first call in a process compiles with
numba).

A result is cached in memory and, once every trace in it is complete, on disk next to the first
trace of the set: `<trace>.proj-<method>-<key>.npz` (np.savez, read back with
allow_pickle=False). The key hashes the method, its parameters and each trace's id, mtime and
size, so a re-written trace gets a new projection and an old cache file is never mistaken for
a current one.

`ProjectionService.request()` is what the page polls: it answers at once with "ready", or
starts the fit on a background thread and reports its phase, progress and elapsed time. While a
refit of a growing (live) recording runs, the previous projection of the same recordings and
method is returned as "stale" so the views keep drawing.
"""
from __future__ import annotations

import hashlib
import io
import json
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcrr_core.atomic_io import write_bytes_atomic
from mcrr_core.replay.trace import TraceError

from ..projection import pca_2d
from .data import UnsafePath, file_stamp, load_view, resolve_id
from .server_guard import LIMITS, prune_projection_cache

METHODS = {"pca": "PCA", "tsne": "t-SNE", "umap": "UMAP"}
PARAMS = {"pca": {}, "tsne": {"perplexity": 30.0, "max_iter": 1000, "init": "pca", "random_state": 0},
          "umap": {"n_neighbors": 15, "min_dist": 0.1, "random_state": 0}}
CACHE_VERSION = 1
SYNC_PCA_MAX_POINTS = 50_000   # PCA below this size is fitted inside the request (milliseconds)
ABANDONED_S = 2.0              # a queued fit nobody polled for this long is dropped (the page polls every 0.3 s)


# ------------------------------------------------------------------ fitting
def fit_2d(x: np.ndarray, method: str) -> np.ndarray:
    """[P, D] -> [P, 2] float32 by PCA, t-SNE or UMAP (deterministic for a given input)."""
    if method not in METHODS:
        raise ValueError(f"unknown projection method {method!r}; expected one of {', '.join(METHODS)}")
    x = np.asarray(x, dtype=np.float64)
    P = x.shape[0]
    if P == 0:
        return np.zeros((0, 2), np.float32)
    x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    if method == "pca" or P < 8:
        return pca_2d(x)[0]
    if method == "tsne":
        from sklearn.manifold import TSNE
        p = PARAMS["tsne"]
        tsne = TSNE(n_components=2, perplexity=min(p["perplexity"], (P - 1) / 3.0), max_iter=p["max_iter"],
                    init=p["init"], learning_rate="auto", random_state=p["random_state"], n_jobs=1)
        return tsne.fit_transform(x).astype(np.float32)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "n_jobs overridden by random_state" and numba notes
        import umap
        p = PARAMS["umap"]
        reducer = umap.UMAP(n_components=2, n_neighbors=min(p["n_neighbors"], P - 1), min_dist=p["min_dist"],
                            random_state=p["random_state"])
        return reducer.fit_transform(x).astype(np.float32)


# ------------------------------------------------------------------ results and cache files
@dataclass
class Projection:
    key: str
    method: str
    ids: tuple[str, ...]
    coords: list[np.ndarray]          # one [T_r, N_r, 2] per recording, in ids order
    seconds: float = 0.0              # time the fit took
    source: str = "fitted"            # "fitted" or "disk cache"
    extent: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)

    def __post_init__(self):
        allc = np.concatenate([c.reshape(-1, 2) for c in self.coords]) if self.coords else np.zeros((0, 2))
        if len(allc):
            x0, y0 = allc.min(axis=0)
            x1, y1 = allc.max(axis=0)
            px, py = 0.06 * max(x1 - x0, 1e-6), 0.06 * max(y1 - y0, 1e-6)
            self.extent = (float(x0 - px), float(x1 + px), float(y0 - py), float(y1 + py))

    @property
    def n_points(self) -> int:
        return int(sum(c.shape[0] * c.shape[1] for c in self.coords))

    def for_id(self, rid: str) -> np.ndarray | None:
        try:
            return self.coords[self.ids.index(rid)]
        except ValueError:
            return None


def projection_key(entries: list[tuple[str, int, int]], method: str) -> str:
    blob = json.dumps({"v": CACHE_VERSION, "method": method, "params": PARAMS.get(method, {}),
                       "traces": [list(e) for e in entries]}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_path(first_trace: Path, method: str, key: str) -> Path:
    return first_trace.with_name(f"{first_trace.name}.proj-{method}-{key}.npz")


def save_cache(path: Path, proj: Projection) -> None:
    buf = io.BytesIO()
    shapes = np.array([c.shape[:2] for c in proj.coords], dtype=np.int64).reshape(-1, 2)
    np.savez(buf, coords=np.concatenate([c.reshape(-1, 2) for c in proj.coords]).astype(np.float32),
             shapes=shapes, key=np.array(proj.key), method=np.array(proj.method),
             ids=np.array(list(proj.ids)), seconds=np.array(proj.seconds))
    write_bytes_atomic(path, buf.getvalue())


def load_cache(path: Path, key: str, ids: tuple[str, ...], shapes: list[tuple[int, int]]) -> Projection | None:
    """The cached projection if the file exists and matches exactly; None otherwise."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or tuple(str(s) for s in z["ids"]) != tuple(ids):
                return None
            got = [tuple(int(v) for v in s) for s in z["shapes"]]
            coords = z["coords"].astype(np.float32)
            method, seconds = str(z["method"]), float(z["seconds"])
    except (OSError, ValueError, KeyError, EOFError):
        return None  # damaged cache: fit again (and overwrite it)
    if got != [tuple(s) for s in shapes] or coords.shape != (sum(t * n for t, n in got), 2):
        return None
    out, i = [], 0
    for t, n in got:
        out.append(coords[i:i + t * n].reshape(t, n, 2))
        i += t * n
    return Projection(key=key, method=method, ids=tuple(ids), coords=out, seconds=seconds, source="disk cache")


# ------------------------------------------------------------------ the service the page polls
@dataclass
class Status:
    state: str                        # ready | stale | running | queued | error | empty
    key: str = ""
    method: str = "pca"
    ids: tuple[str, ...] = ()
    projection: Projection | None = None
    phase: str = ""
    fraction: float | None = None     # known progress in [0, 1], None while fitting
    elapsed: float = 0.0
    error: str | None = None

    def as_store(self) -> dict:
        """What the page keeps (small; the arrays stay on the server)."""
        return {"key": self.key, "state": self.state, "method": self.method, "ids": list(self.ids),
                "shown": self.projection.key if self.projection else None, "error": self.error}


@dataclass
class _Job:
    key: str
    family: tuple
    state: str = "queued"
    phase: str = "queued"
    fraction: float | None = 0.0
    started: float = field(default_factory=time.monotonic)
    finished: float | None = None
    error: str | None = None
    wanted: float = field(default_factory=time.monotonic)   # last time the page asked for it


class ProjectionService:
    def __init__(self, max_results: int = 32):
        self._lock = threading.Lock()
        self._results: "OrderedDict[str, Projection]" = OrderedDict()
        self._latest: dict[tuple, str] = {}    # family -> key of its newest result
        self._jobs: dict[str, _Job] = {}
        self._max = max_results
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcrr-projection")

    # -- lookups
    def get(self, key: str | None) -> Projection | None:
        if not key:
            return None
        with self._lock:
            return self._results.get(key)

    def _remember(self, proj: Projection, family: tuple) -> None:
        with self._lock:
            self._results[proj.key] = proj
            self._results.move_to_end(proj.key)
            self._latest[family] = proj.key
            while len(self._results) > self._max:
                self._results.popitem(last=False)

    def _stale(self, family: tuple) -> Projection | None:
        key = self._latest.get(family)
        return self._results.get(key) if key else None

    # -- the request
    def request(self, root: str | Path, ids, method: str) -> Status:
        method = method if method in METHODS else "pca"
        ids = tuple(dict.fromkeys(i for i in (ids or []) if i))
        if not ids:
            return Status(state="empty", method=method)
        if len(ids) > LIMITS.ids_per_request:
            return Status(state="error", method=method, error=f"{len(ids)} recordings in one projection, "
                                                                f"at most {LIMITS.ids_per_request}")
        try:
            paths = [resolve_id(root, rid) for rid in ids]
            stamps = [file_stamp(p) for p in paths]
        except (UnsafePath, OSError) as e:
            return Status(state="error", method=method, ids=ids, error=str(e))
        key = projection_key([(rid, *st) for rid, st in zip(ids, stamps)], method)
        family = (method, ids)
        with self._lock:
            if key in self._results:
                self._results.move_to_end(key)
                return Status(state="ready", key=key, method=method, ids=ids, projection=self._results[key])
            job = self._jobs.get(key)
            if job is not None:
                job.wanted = time.monotonic()
                return self._job_status(job, method, ids)
            busy = [j for j in self._jobs.values() if j.family == family and j.state in ("queued", "running")]
            if busy:  # a refit of these recordings is under way: keep showing the last result
                busy[0].wanted = time.monotonic()
                return self._job_status(busy[0], method, ids)
        # not in memory: the disk cache, or a fit
        shapes = None
        try:
            views = [load_view(p) for p in paths]
            shapes = [(v.T, v.N) for v in views]
        except TraceError as e:
            return Status(state="error", key=key, method=method, ids=ids, error=str(e))
        cached = load_cache(cache_path(paths[0], method, key), key, ids, shapes)
        if cached is not None:
            self._remember(cached, family)
            return Status(state="ready", key=key, method=method, ids=ids, projection=cached)
        job = _Job(key=key, family=family)
        if method == "pca" and sum(t * n for t, n in shapes) <= SYNC_PCA_MAX_POINTS:
            self._run(job, root, ids, paths, method)
            if job.state == "error":
                return Status(state="error", key=key, method=method, ids=ids, error=job.error)
            return Status(state="ready", key=key, method=method, ids=ids, projection=self.get(key))
        with self._lock:
            self._jobs[key] = job
        self._pool.submit(self._run, job, root, ids, paths, method)
        with self._lock:
            return self._job_status(job, method, ids)

    def _job_status(self, job: _Job, method: str, ids: tuple) -> Status:
        # called with the lock held
        if job.state == "done" and job.key in self._results:
            return Status(state="ready", key=job.key, method=method, ids=ids, projection=self._results[job.key])
        if job.state == "error":
            return Status(state="error", key=job.key, method=method, ids=ids, error=job.error,
                          projection=self._stale((method, ids)))
        stale = self._stale((method, ids))
        elapsed = (job.finished or time.monotonic()) - job.started
        return Status(state="stale" if stale is not None else job.state, key=job.key, method=method, ids=ids,
                      projection=stale, phase=job.phase, fraction=job.fraction, elapsed=elapsed)

    def wait(self, root, ids, method, timeout: float = 120.0) -> Status:
        """Block until the projection is ready or failed (tests, benchmark, warm-up)."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.request(root, ids, method)
            if st.state in ("ready", "error", "empty") or time.monotonic() > deadline:
                return st
            time.sleep(0.05)

    # -- the fit (background thread, or inline for PCA)
    def _run(self, job: _Job, root, ids, paths, method) -> None:
        if job.state == "queued" and time.monotonic() - job.wanted > ABANDONED_S:
            with self._lock:  # nobody asked for it lately (the selection moved on): skip the fit
                self._jobs.pop(job.key, None)
            return
        job.state, job.started = "running", time.monotonic()
        try:
            views = []
            for k, p in enumerate(paths):
                job.phase, job.fraction = f"reading trace {k + 1}/{len(paths)}", 0.1 * k / len(paths)
                views.append(load_view(p))
            dims = sorted({v.points.shape[-1] for v in views})
            if len(dims) > 1:
                raise ValueError("these recordings have role vectors of different widths "
                                 f"({', '.join(map(str, dims))}); project recordings of one checkpoint family together")
            x = np.concatenate([v.points.reshape(-1, v.points.shape[-1]) for v in views])
            if len(x) == 0:
                raise ValueError("no steps recorded yet")
            job.phase, job.fraction = f"fitting {METHODS[method]} on {len(x):,} points", None
            if method == "umap":
                job.phase += " (a process's first UMAP compiles with numba)"
            t0 = time.perf_counter()
            y = fit_2d(x, method)
            seconds = time.perf_counter() - t0
            coords, i = [], 0
            for v in views:
                n = v.T * v.N
                coords.append(y[i:i + n].reshape(v.T, v.N, 2))
                i += n
            proj = Projection(key=job.key, method=method, ids=tuple(ids), coords=coords, seconds=seconds)
            if all(not v.running for v in views):   # a live trace's projection stays in memory
                job.phase = "saving cache"
                try:
                    save_cache(cache_path(paths[0], method, job.key), proj)
                    prune_projection_cache(root)   # the oldest cache files go past LIMITS.projection_cache_bytes
                except OSError:
                    pass  # read-only recordings: memory only
            self._remember(proj, job.family)
            job.state, job.phase, job.fraction = "done", "done", 1.0
        except Exception as e:  # shown in the page; the app keeps running
            job.state, job.error = "error", f"{METHODS.get(method, method)} projection failed: {e}"
        finally:
            job.finished = time.monotonic()
            with self._lock:
                # keep failed jobs (so a broken input is not refitted on every poll); drop done ones
                if job.state == "done":
                    self._jobs.pop(job.key, None)
