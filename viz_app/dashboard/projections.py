"""2-D projections of role embeddings: one fit over every step of the chosen recordings.

Fitting all steps (and all chosen recordings) at once keeps positions comparable over time and
across tasks. Methods: "pca" (SVD, milliseconds), "tsne" (scikit-learn: chosen over openTSNE by
measurement, see docs/dashboard.md; its iterations are counted, so the page shows progress and
the time left), "umap" (umap-learn, n_neighbors 15, fixed
random_state; numba compiles it once per machine into a cache folder, `NUMBA_CACHE_DIR`).
More than MAX_FIT_POINTS points: the fit runs on an even subsample and the other points are
placed into that map (UMAP's `transform`; for t-SNE, the mean of the 5 nearest fitted points),
and the page says so.

A result is cached in memory and, once every trace in it is complete, on disk next to the first
trace of the set: `<trace>.proj-<method>-<key>.npz` (np.savez, read back with
allow_pickle=False). The key hashes the method, its parameters and each trace's id, mtime and
size, so a re-written trace gets a new projection and an old cache file is never mistaken for
a current one. A trace is named in the key by its file name (with its mtime and size), not by its
path under the dashboard's root, so `mcrr replay --projections pca,tsne` can write the files a
dashboard opened on any folder above the traces finds (`precompute`).

`ProjectionService.request()` is what the page polls: it answers at once with "ready", or
starts the fit on a background thread and reports its phase, progress and elapsed time. While a
new fit runs (another method, or a refit of a growing live recording), the newest projection of
the same recordings is returned as "stale" so the views keep drawing it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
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
PARAMS = {
    "pca": {},
    # 500 iterations (250 of them early exaggeration): the trustworthiness of 1,000 in half the
    # time (docs/dashboard.md)
    "tsne": {"perplexity": 30.0, "max_iter": 500, "init": "pca", "random_state": 0},
    "umap": {"n_neighbors": 15, "min_dist": 0.1, "random_state": 0},
}
CACHE_VERSION = 2
MAX_FIT_POINTS = 20_000  # t-SNE / UMAP fit at most this many points; the rest are placed by transform
SYNC_PCA_MAX_POINTS = 50_000  # PCA below this size is fitted inside the request (milliseconds)
# a fit nobody asked about for this long is dropped (queued) or stopped at its next progress
# report (running t-SNE): a page polls every 0.3 s while it waits, one poll at a time, so a busy
# server's slow answers must not look like a page gone
ABANDONED_S = 15.0


# ------------------------------------------------------------------ fitting
Progress = "callable[[int, int], None] | None"  # (iterations done, iterations in all)


def fit_2d(x: np.ndarray, method: str, progress=None) -> np.ndarray:
    """[P, D] -> [P, 2] float32 by PCA, t-SNE or UMAP (deterministic for a given input).

    `progress(done, total)` is called as the optimiser runs (t-SNE: every 10 iterations)."""
    return fit_2d_info(x, method, progress)[0]


def fit_2d_info(x: np.ndarray, method: str, progress=None, max_fit: int = MAX_FIT_POINTS):
    """fit_2d and how many points the fit itself saw (the others were placed by transform)."""
    if method not in METHODS:
        raise ValueError(f"unknown projection method {method!r}; expected one of {', '.join(METHODS)}")
    x = np.asarray(x, dtype=np.float64)
    P = x.shape[0]
    if P == 0:
        return np.zeros((0, 2), np.float32), 0
    x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    if method == "pca" or P < 8:
        return pca_2d(x)[0], P
    fit_idx = np.arange(P) if P <= max_fit else np.linspace(0, P - 1, max_fit).round().astype(np.int64)
    rest = np.setdiff1d(np.arange(P), fit_idx)
    out = np.zeros((P, 2), np.float32)
    if method == "tsne":
        out[fit_idx], rest_y = _tsne(x[fit_idx], x[rest], progress)
    else:
        out[fit_idx], rest_y = _umap(x[fit_idx], x[rest])
    if len(rest):
        out[rest] = rest_y
    return out, len(fit_idx)


_TSNE_PROGRESS = threading.local()  # the progress callback of the t-SNE running on this thread


def _install_tsne_progress() -> bool:
    """Count scikit-learn's t-SNE iterations: its optimiser (`_t_sne._gradient_descent`, a private
    function) evaluates the objective once per iteration, so wrapping the objective counts them.
    The wrapper reports only on a thread whose fit asked for it; False if sklearn lacks the hook."""
    from sklearn.manifold import _t_sne

    orig = getattr(_t_sne, "_gradient_descent", None)
    if orig is None:
        return False
    if getattr(orig, "_mcrr_counting", False):
        return True

    def gradient_descent(objective, p0, it, max_iter, *args, **kwargs):
        cb = getattr(_TSNE_PROGRESS, "callback", None)
        if cb is None:
            return orig(objective, p0, it, max_iter, *args, **kwargs)
        done = [it]

        def counted(p, *a, **kw):
            done[0] += 1
            if done[0] % 10 == 0:
                cb(done[0])
            return objective(p, *a, **kw)

        return orig(counted, p0, it, max_iter, *args, **kwargs)

    gradient_descent._mcrr_counting = True
    _t_sne._gradient_descent = gradient_descent
    return True


def _tsne(x: np.ndarray, rest: np.ndarray, progress=None):
    """scikit-learn's Barnes-Hut t-SNE (measured faster on this machine than openTSNE's
    FFT t-SNE, with the same trustworthiness: docs/dashboard.md). Points beyond the fit are
    placed at the mean of their 5 nearest fitted neighbours' positions (t-SNE has no transform)."""
    from sklearn.manifold import TSNE

    p = PARAMS["tsne"]
    P = x.shape[0]
    total = p["max_iter"]
    hooked = progress is not None and _install_tsne_progress()
    if hooked:
        _TSNE_PROGRESS.callback = lambda done: progress(min(done, total), total)
    try:
        tsne = TSNE(
            n_components=2,
            perplexity=min(p["perplexity"], (P - 1) / 3.0),
            max_iter=p["max_iter"],
            init=p["init"],
            learning_rate="auto",
            random_state=p["random_state"],
            n_jobs=1,
        )
        y = tsne.fit_transform(x).astype(np.float32)
    finally:
        _TSNE_PROGRESS.callback = None
    if progress is not None:
        progress(total, total)
    rest_y = None
    if len(rest):
        from sklearn.neighbors import NearestNeighbors

        nn = NearestNeighbors(n_neighbors=min(5, P)).fit(x)
        idx = nn.kneighbors(rest, return_distance=False)
        rest_y = y[idx].mean(axis=1).astype(np.float32)
    return y, rest_y


def numba_cache_dir() -> str:
    """Where numba keeps UMAP's compiled functions: compiled once per machine, not per process."""
    d = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "mcrr", "numba"
    )
    os.environ["NUMBA_CACHE_DIR"] = d
    return d


def umap_compiled() -> bool:
    """Whether numba's cache already holds compiled functions (index files *.nbi) of this
    install of umap-learn, in the folder numba's own cache locator names for it."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("umap")
    if spec is None or not spec.origin:
        return False
    from numba.core.caching import _CacheLocator

    sub = _CacheLocator.get_suitable_cache_subpath(spec.origin)
    return any((Path(numba_cache_dir()) / sub).glob("*.nbi"))


def _umap(x: np.ndarray, rest: np.ndarray):
    import warnings

    numba_cache_dir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "n_jobs overridden by random_state" and numba notes
        import umap

        p = PARAMS["umap"]
        reducer = umap.UMAP(
            n_components=2,
            n_neighbors=min(p["n_neighbors"], x.shape[0] - 1),
            min_dist=p["min_dist"],
            random_state=p["random_state"],
        )
        y = reducer.fit_transform(x).astype(np.float32)
        rest_y = reducer.transform(rest).astype(np.float32) if len(rest) else None
    return y, rest_y


def explained_variance(x: np.ndarray) -> tuple[float, float]:
    """Fraction of the total variance along PCA's first two axes (for the axis titles)."""
    x = np.nan_to_num(np.asarray(x, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if x.ndim != 2 or x.size == 0:
        return (0.0, 0.0)
    ratio = pca_2d(x)[1]
    return (float(ratio[0]), float(ratio[1]))


# ------------------------------------------------------------------ results and cache files
@dataclass
class Projection:
    key: str
    method: str
    ids: tuple[str, ...]
    coords: list[np.ndarray]  # one [T_r, N_r, 2] per recording, in ids order
    seconds: float = 0.0  # time the fit took
    source: str = "fitted"  # "fitted" or "disk cache"
    extent: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)
    fitted_points: int = -1  # points the fit itself saw (< n_points: the rest placed by transform)
    explained: tuple[float, ...] = ()  # PCA: fraction of the variance along each axis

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


def trace_token(rid: str) -> str:
    """How a trace is named in a projection key and cache file: its file name, not its path under
    the dashboard's root (with mtime and size it still tells every file version apart)."""
    return str(rid).replace("\\", "/").rsplit("/", 1)[-1]


def projection_key(entries: list[tuple[str, int, int]], method: str) -> str:
    blob = json.dumps(
        {
            "v": CACHE_VERSION,
            "method": method,
            "params": PARAMS.get(method, {}),
            "traces": [[trace_token(e[0]), *e[1:]] for e in entries],
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_path(first_trace: Path, method: str, key: str) -> Path:
    return first_trace.with_name(f"{first_trace.name}.proj-{method}-{key}.npz")


def save_cache(path: Path, proj: Projection) -> None:
    buf = io.BytesIO()
    shapes = np.array([c.shape[:2] for c in proj.coords], dtype=np.int64).reshape(-1, 2)
    np.savez(
        buf,
        coords=np.concatenate([c.reshape(-1, 2) for c in proj.coords]).astype(np.float32),
        shapes=shapes,
        key=np.array(proj.key),
        method=np.array(proj.method),
        ids=np.array([trace_token(i) for i in proj.ids]),
        seconds=np.array(proj.seconds),
        fitted_points=np.array(proj.fitted_points),
        explained=np.array(proj.explained, dtype=np.float64),
    )
    write_bytes_atomic(path, buf.getvalue())


def load_cache(path: Path, key: str, ids: tuple[str, ...], shapes: list[tuple[int, int]]) -> Projection | None:
    """The cached projection if the file exists and matches exactly; None otherwise."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or tuple(str(s) for s in z["ids"]) != tuple(trace_token(i) for i in ids):
                return None
            got = [tuple(int(v) for v in s) for s in z["shapes"]]
            coords = z["coords"].astype(np.float32)
            method, seconds = str(z["method"]), float(z["seconds"])
            fitted = int(z["fitted_points"]) if "fitted_points" in z.files else -1
            explained = tuple(float(v) for v in z["explained"]) if "explained" in z.files else ()
    except (OSError, ValueError, KeyError, EOFError):
        return None  # damaged cache: fit again (and overwrite it)
    if got != [tuple(s) for s in shapes] or coords.shape != (sum(t * n for t, n in got), 2):
        return None
    out, i = [], 0
    for t, n in got:
        out.append(coords[i : i + t * n].reshape(t, n, 2))
        i += t * n
    return Projection(
        key=key,
        method=method,
        ids=tuple(ids),
        coords=out,
        seconds=seconds,
        source="disk cache",
        fitted_points=fitted,
        explained=explained,
    )


# ------------------------------------------------------------------ the service the page polls
@dataclass
class Status:
    state: str  # ready | stale | running | queued | error | empty
    key: str = ""
    method: str = "pca"
    ids: tuple[str, ...] = ()
    projection: Projection | None = None
    phase: str = ""
    fraction: float | None = None  # known progress in [0, 1], None while fitting
    elapsed: float = 0.0
    error: str | None = None
    iterations: tuple[int, int] | None = None  # (done, total) of the optimiser, when it reports them
    eta: float | None = None  # seconds left, extrapolated from the iterations so far

    def as_store(self) -> dict:
        """What the page keeps (small; the arrays stay on the server)."""
        return {
            "key": self.key,
            "state": self.state,
            "method": self.method,
            "ids": list(self.ids),
            "shown": self.projection.key if self.projection else None,
            "error": self.error,
        }


class _Abandoned(Exception):
    """Raised from a fit's progress report when no page has asked for the fit for ABANDONED_S."""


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
    wanted: float = field(default_factory=time.monotonic)  # last time the page asked for it
    iterations: tuple[int, int] | None = None
    fit_started: float | None = None
    first_report: tuple[float, int] | None = None  # (time, iterations done) of the first progress report


class ProjectionService:
    def __init__(self, max_results: int = 32):
        self._lock = threading.Lock()
        self._results: OrderedDict[str, Projection] = OrderedDict()
        self._latest: dict[tuple, str] = {}  # family -> key of its newest result
        self._latest_ids: dict[tuple, str] = {}  # recordings -> key of their newest result, any method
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
            self._latest_ids[family[1]] = proj.key
            while len(self._results) > self._max:
                self._results.popitem(last=False)

    def _stale(self, family: tuple) -> Projection | None:
        """What to draw while `family` fits: its own last result (a live trace that grew), else the
        newest result of the same recordings by any method (the user switched method)."""
        for key in (self._latest.get(family), self._latest_ids.get(family[1])):
            if key and key in self._results:
                return self._results[key]
        return None

    # -- the request
    def request(self, root: str | Path, ids, method: str) -> Status:
        method = method if method in METHODS else "pca"
        ids = tuple(dict.fromkeys(i for i in (ids or []) if i))
        if not ids:
            return Status(state="empty", method=method)
        if len(ids) > LIMITS.ids_per_request:
            return Status(
                state="error",
                method=method,
                error=f"{len(ids)} recordings in one projection, at most {LIMITS.ids_per_request}",
            )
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
            return Status(
                state="error",
                key=job.key,
                method=method,
                ids=ids,
                error=job.error,
                projection=self._stale((method, ids)),
            )
        stale = self._stale((method, ids))
        now = job.finished or time.monotonic()
        elapsed = now - job.started
        eta = None
        if job.iterations and job.first_report is not None:
            done, total = job.iterations
            t_first, done_first = job.first_report
            if done > done_first:
                eta = (now - t_first) / (done - done_first) * max(total - done, 0)
        return Status(
            state="stale" if stale is not None else job.state,
            key=job.key,
            method=method,
            ids=ids,
            projection=stale,
            phase=job.phase,
            fraction=job.fraction,
            elapsed=elapsed,
            iterations=job.iterations,
            eta=eta,
        )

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
                raise ValueError(
                    "these recordings have role vectors of different widths "
                    f"({', '.join(map(str, dims))}); project recordings of one checkpoint family together"
                )
            x = np.concatenate([v.points.reshape(-1, v.points.shape[-1]) for v in views])
            if len(x) == 0:
                raise ValueError("no steps recorded yet")
            job.phase, job.fraction = f"fitting {METHODS[method]} on {min(len(x), MAX_FIT_POINTS):,} points", None
            if len(x) > MAX_FIT_POINTS and method != "pca":
                job.phase += f" (of {len(x):,}; the rest placed by transform)"
            if method == "umap":
                job.phase += (
                    f" · numba compiles UMAP on its first use on this machine (minutes), into {numba_cache_dir()}; "
                    "later fits take seconds"
                    if not umap_compiled()
                    else " (compiled functions from numba's cache)"
                )
            job.fit_started = time.monotonic()

            def progress(done, total):
                if time.monotonic() - job.wanted > ABANDONED_S:
                    raise _Abandoned  # no page has asked for it lately: the core goes to the fits asked for
                if job.first_report is None:  # the rate is timed from here: the neighbour search before
                    job.first_report = (time.monotonic(), int(done))  # the first iteration is not one
                job.iterations, job.fraction = (int(done), int(total)), 0.1 + 0.9 * done / max(total, 1)
                job.phase = f"iteration {done:,} / {total:,}"

            t0 = time.perf_counter()
            y, fitted = fit_2d_info(x, method, progress)
            seconds = time.perf_counter() - t0
            coords, i = [], 0
            for v in views:
                n = v.T * v.N
                coords.append(y[i : i + n].reshape(v.T, v.N, 2))
                i += n
            proj = Projection(
                key=job.key,
                method=method,
                ids=tuple(ids),
                coords=coords,
                seconds=seconds,
                fitted_points=fitted,
                explained=explained_variance(x) if method == "pca" else (),
            )
            if all(not v.running for v in views):  # a live trace's projection stays in memory
                job.phase = "saving cache"
                try:
                    save_cache(cache_path(paths[0], method, job.key), proj)
                    prune_projection_cache(root)  # the oldest cache files go past LIMITS.projection_cache_bytes
                except OSError:
                    pass  # read-only recordings: memory only
            self._remember(proj, job.family)
            job.state, job.phase, job.fraction = "done", "done", 1.0
        except _Abandoned:
            job.state = "abandoned"
        except Exception as e:  # shown in the page; the app keeps running
            job.state, job.error = "error", f"{METHODS.get(method, method)} projection failed: {e}"
        finally:
            job.finished = time.monotonic()
            with self._lock:
                # keep failed jobs (so a broken input is not refitted on every poll); drop done ones
                if job.state in ("done", "abandoned"):
                    self._jobs.pop(job.key, None)


# ------------------------------------------------------------------ fitted at replay time
def precompute(traces, methods=("pca",), log=print) -> list[Path]:
    """Fit each trace on its own by each method and write the cache files the dashboard reads
    (`mcrr replay --projections pca,tsne,umap`). Returns the files written."""
    out = []
    for path in map(Path, traces):
        for method in methods:
            if method not in METHODS:
                raise ValueError(f"unknown projection method {method!r}; expected one of {', '.join(METHODS)}")
            st = ProjectionService().wait(path.parent, [path.name], method, timeout=3600)
            if st.state != "ready":
                raise RuntimeError(st.error or f"{method} projection of {path} did not finish")
            out.append(cache_path(path, method, st.key))
            log(
                f"projection {METHODS[method]} of {path.name}: {st.projection.n_points:,} points in "
                f"{st.projection.seconds:.1f} s -> {out[-1]}"
            )
    return out
