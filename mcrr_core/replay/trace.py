"""One replayed episode = one trace file: columnar arrays + a JSON header, pickle-free.

File: `<dir>/episode_<k>.trace.safetensors` (safetensors: a JSON header then raw arrays; our own
header is the JSON string in the metadata key "mcrr_trace"). A replay that is still running
rewrites its file atomically every few steps with status "running"; the final write says
"complete".

Arrays (T = number of steps; unit arrays have T+1 rows: the state before each step and after
the last; U = N agents then M enemies; A = 6 + S actions; E = N-1+M entities per agent):
    unit_pos [T+1, U, 2] f32   unit_hp, unit_shield [T+1, U] f32   unit_alive [T+1, U] u8
    unit_target [T+1, U] i32   (unit index a unit attacks/heals during step t, -1 none)
    unit_hp_max, unit_shield_max [U] f32   unit_type [U] i32 (layout.UNIT_TYPES)   unit_team [U] i32
    action [T, N] i32   avail [T, N, A] u8   q [T, N, A] f32 (NaN where unavailable)   q_chosen [T, N]
    embedding [T, N, H] f32 (e_i^t)   role [T, N, R] f32 (z_i^t; R=0 without a role encoder)
    entity_attention [T, N, heads, E] f32   mixer_attention [T, N, 1+N+M] f32
    reward [T] f32   q_tot [T] f32
    cluster_step [T, N] i32   k-means per step on the header's cluster_on vector ("role": z, the
                              default; "embedding": e) over the alive agents (-1 dead), labels
                              matched step to step (Hungarian on centroids) so a colour is one role
    cluster_episode [T, N] i32   one k-means over all steps of the episode
    cluster_quality [T] f32   silhouette of cluster_step at each step, in the clustered space (NaN
                              where undefined)

Optional header field "gamma" (the checkpoint's discount): with it, return_to_go() gives the
discounted return from each step on, the quantity Q_tot estimates.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from ..atomic_io import write_bytes_atomic

TRACE_FORMAT = "mcrr-trace"
TRACE_VERSION = 1
TRACE_SUFFIX = ".trace.safetensors"
HEADER_KEY = "mcrr_trace"

REQUIRED_HEADER = ("format", "version", "status", "checkpoint", "variant", "series", "task", "task_kind",
                   "seed", "episode", "n_agents", "n_enemies", "n_steps", "unit_names", "entity_names",
                   "mixer_token_names", "n_clusters", "won", "return")

# name -> (dtype, shape spec); spec letters: T steps, T1 = T+1, U units, N agents, A actions,
# H embedding, R role, h heads, E entities, X mixer tokens (1+N+M), 2 = literal
ARRAY_SPECS: dict[str, tuple[str, tuple[str, ...]]] = {
    "unit_pos": ("float32", ("T1", "U", "2")),
    "unit_hp": ("float32", ("T1", "U")),
    "unit_shield": ("float32", ("T1", "U")),
    "unit_alive": ("uint8", ("T1", "U")),
    "unit_target": ("int32", ("T1", "U")),
    "unit_hp_max": ("float32", ("U",)),
    "unit_shield_max": ("float32", ("U",)),
    "unit_type": ("int32", ("U",)),
    "unit_team": ("int32", ("U",)),
    "action": ("int32", ("T", "N")),
    "avail": ("uint8", ("T", "N", "A")),
    "q": ("float32", ("T", "N", "A")),
    "q_chosen": ("float32", ("T", "N")),
    "embedding": ("float32", ("T", "N", "H")),
    "role": ("float32", ("T", "N", "R")),
    "entity_attention": ("float32", ("T", "N", "h", "E")),
    "mixer_attention": ("float32", ("T", "N", "X")),
    "reward": ("float32", ("T",)),
    "q_tot": ("float32", ("T",)),
    "cluster_step": ("int32", ("T", "N")),
    "cluster_episode": ("int32", ("T", "N")),
    "cluster_quality": ("float32", ("T",)),
}


class TraceError(ValueError):
    """A trace file that cannot be used; the message is one line naming the file."""


@dataclass
class Trace:
    header: dict
    arrays: dict[str, np.ndarray]
    path: Path | None = None

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def n_steps(self) -> int:
        return int(self.header["n_steps"])

    @property
    def n_agents(self) -> int:
        return int(self.header["n_agents"])

    @property
    def complete(self) -> bool:
        return self.header["status"] == "complete"

    def return_to_go(self) -> np.ndarray | None:
        """[T] G_t = sum_k>=t gamma^(k-t) r_k, or None when the header has no gamma (traces
        written before it was recorded)."""
        gamma = self.header.get("gamma")
        return None if gamma is None else discounted_return_to_go(self.arrays["reward"], float(gamma))


def discounted_return_to_go(reward: np.ndarray, gamma: float) -> np.ndarray:
    """reward [T] -> [T] float32, G_t = r_t + gamma G_(t+1), G_T = 0: the episode's own
    discounted return from each step (truncated at its end, also at a time-out)."""
    out = np.zeros(len(reward), np.float64)
    running = 0.0
    for t in range(len(reward) - 1, -1, -1):
        running = float(reward[t]) + gamma * running
        out[t] = running
    return out.astype(np.float32)


def _dims(header: dict, arrays: dict[str, np.ndarray]) -> dict[str, int]:
    T = int(header["n_steps"])
    N, M = int(header["n_agents"]), int(header["n_enemies"])
    return {"T": T, "T1": T + 1, "U": N + M, "N": N, "E": N - 1 + M, "X": 1 + N + M, "2": 2,
            "A": arrays["avail"].shape[-1] if "avail" in arrays else -1,
            "H": arrays["embedding"].shape[-1] if "embedding" in arrays else -1,
            "R": arrays["role"].shape[-1] if "role" in arrays else -1,
            "h": arrays["entity_attention"].shape[2] if "entity_attention" in arrays and
            arrays["entity_attention"].ndim == 4 else -1}


def validate(header: dict, arrays: dict[str, np.ndarray], where: str) -> None:
    if header.get("format") != TRACE_FORMAT:
        raise TraceError(f"{where}: not an mcrr trace (format {header.get('format')!r}, expected {TRACE_FORMAT!r})")
    if header.get("version") != TRACE_VERSION:
        raise TraceError(f"{where}: trace format version {header.get('version')!r} is not supported "
                         f"(this mcrr reads version {TRACE_VERSION}); replay the checkpoint again")
    for key in REQUIRED_HEADER:
        if key not in header:
            raise TraceError(f"{where}: header field {key!r} missing")
    dims = _dims(header, arrays)
    for name, (dtype, spec) in ARRAY_SPECS.items():
        if name not in arrays:
            raise TraceError(f"{where}: array {name!r} missing")
        arr = arrays[name]
        expected = tuple(dims[s] for s in spec)
        if str(arr.dtype) != dtype or arr.shape != expected:
            raise TraceError(f"{where}: array {name!r} is {arr.dtype}{list(arr.shape)}, expected {dtype}{list(expected)}")
    if len(header["entity_names"]) != dims["N"] or any(len(n) != dims["E"] for n in header["entity_names"]):
        raise TraceError(f"{where}: header entity_names must list {dims['E']} names for each of {dims['N']} agents")


def encode(trace: Trace) -> bytes:
    validate(trace.header, trace.arrays, str(trace.path or "trace"))
    arrays = {k: np.ascontiguousarray(v) for k, v in trace.arrays.items()}
    return st_save(arrays, metadata={HEADER_KEY: json.dumps(trace.header)})


def save_trace(trace: Trace, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, encode(trace))
    trace.path = path
    return path


def _read_header_bytes(data: bytes, where: str, file_size: int | None = None) -> dict:
    if len(data) < 8:
        raise TraceError(f"{where}: truncated (only {len(data)} bytes)")
    n = int.from_bytes(data[:8], "little")
    if n <= 0 or 8 + n > len(data):
        raise TraceError(f"{where}: truncated or not a safetensors file (header of {n} bytes, file {len(data)})")
    try:
        table = json.loads(data[8:8 + n])
        meta = table.get("__metadata__") or {}
        header = json.loads(meta[HEADER_KEY])
    except (ValueError, KeyError, TypeError, AttributeError):
        raise TraceError(f"{where}: not an mcrr trace (no {HEADER_KEY!r} header)") from None
    body = max((v["data_offsets"][1] for k, v in table.items() if k != "__metadata__"), default=0)
    if file_size is not None and file_size < 8 + n + body:
        raise TraceError(f"{where}: truncated ({file_size} bytes, expected {8 + n + body})")
    return header


def read_header(path: str | Path) -> dict:
    """Header only (cheap: reads the first bytes), validated for format and version."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            n = int.from_bytes(head, "little") if len(head) == 8 else 0
            data = head + f.read(min(n, 50_000_000))
    except OSError as e:
        raise TraceError(f"{path}: cannot read ({e.strerror})") from None
    header = _read_header_bytes(data, str(path), path.stat().st_size)
    if header.get("format") != TRACE_FORMAT:
        raise TraceError(f"{path}: not an mcrr trace (format {header.get('format')!r})")
    if header.get("version") != TRACE_VERSION:
        raise TraceError(f"{path}: trace format version {header.get('version')!r} is not supported "
                         f"(this mcrr reads version {TRACE_VERSION}); replay the checkpoint again")
    return header


def load_trace(path: str | Path) -> Trace:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise TraceError(f"{path}: cannot read ({e.strerror})") from None
    header = _read_header_bytes(data, str(path), len(data))
    try:
        arrays = st_load(data)
    except (SafetensorError, ValueError) as e:
        raise TraceError(f"{path}: damaged or truncated ({str(e).splitlines()[0]})") from None
    validate(header, arrays, str(path))
    return Trace(header=header, arrays=arrays, path=path)


@dataclass
class TraceInfo:
    path: Path
    header: dict | None = None
    error: str | None = None
    mtime: float = 0.0
    size: int = 0
    extra: dict = field(default_factory=dict)


def list_traces(root: str | Path) -> list[TraceInfo]:
    """Every trace under root (recursively), headers only; unreadable ones carry their error."""
    root = Path(root)
    out = []
    for p in sorted(root.rglob(f"*{TRACE_SUFFIX}")):
        if not p.is_file():
            continue
        st = p.stat()
        try:
            out.append(TraceInfo(path=p, header=read_header(p), mtime=st.st_mtime, size=st.st_size))
        except TraceError as e:
            out.append(TraceInfo(path=p, error=str(e), mtime=st.st_mtime, size=st.st_size))
    return out
