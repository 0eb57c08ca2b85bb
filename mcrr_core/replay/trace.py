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
discounted return from each step on, the quantity Q_tot estimates. Optional "cluster_on":
what the clusters were computed on, "embedding" (e_i) or "role" (z_i).

Every file is checked before its arrays are read: `validate_header` type- and range-checks each
header field a reader uses (counts against LIMITS, `n_clusters` at most the agent count, finite
numbers, name lists as long as the units they name) and `validate_layout` checks the array
table against those sizes and the file size against the table, so a file larger than its
header describes is refused unread. `validate` adds the array values (finite where a view
draws them, indices in range).
"""

from __future__ import annotations

import json
import os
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

REQUIRED_HEADER = (
    "format",
    "version",
    "status",
    "checkpoint",
    "variant",
    "series",
    "task",
    "task_kind",
    "seed",
    "episode",
    "n_agents",
    "n_enemies",
    "n_steps",
    "unit_names",
    "entity_names",
    "mixer_token_names",
    "n_clusters",
    "won",
    "return",
)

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


# Bounds of what a trace may declare (the largest built-in map has 27 units a side; an
# episode limit is a few hundred steps). A header beyond them is refused before any array is read.
LIMITS = {
    "units_per_side": 256,
    "steps": 100_000,
    "embedding": 4096,
    "heads": 64,
    "actions": 1024,
    "text": 256,
    "table_bytes": 16 * 2**20,
    "file_bytes": 4 * 2**30,
}
STATUSES = ("running", "complete")
CLUSTER_ON = ("embedding", "role")
# arrays a view draws: every value finite (q is NaN where an action is unavailable, and
# cluster_quality where a silhouette is undefined, by design)
FINITE_ARRAYS = (
    "unit_pos",
    "unit_hp",
    "unit_shield",
    "unit_hp_max",
    "unit_shield_max",
    "embedding",
    "role",
    "entity_attention",
    "mixer_attention",
    "reward",
    "q_tot",
)
SAFETENSORS_DTYPES = {"float32": "F32", "uint8": "U8", "int32": "I32"}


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


def _dims(header: dict, shapes: dict[str, tuple]) -> dict[str, int]:
    """Sizes by spec letter, from a validated header and the arrays' shapes (name -> shape)."""
    T = int(header["n_steps"])
    N, M = int(header["n_agents"]), int(header["n_enemies"])

    def last(name, ndim, axis=-1):
        shape = shapes.get(name)
        return int(shape[axis]) if shape is not None and len(shape) == ndim else -1

    return {
        "T": T,
        "T1": T + 1,
        "U": N + M,
        "N": N,
        "E": N - 1 + M,
        "X": 1 + N + M,
        "2": 2,
        "A": last("avail", 3),
        "H": last("embedding", 3),
        "R": last("role", 3),
        "h": last("entity_attention", 4, 2),
    }


def _fail(where: str, key: str, expected: str, got) -> TraceError:
    shown = repr(got)
    shown = shown if len(shown) <= 60 else shown[:57] + "..."
    return TraceError(f"{where}: header field {key!r} is {shown}, expected {expected}")


def _int(header: dict, key: str, lo: int, hi: int, where: str) -> int:
    v = header.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise _fail(where, key, f"an integer from {lo} to {hi}", v)
    return v


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _names(header: dict, key: str, n: int, where: str) -> None:
    v = header.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, str) and len(x) <= LIMITS["text"] for x in v):
        raise _fail(where, key, f"a list of {n} names", v)


def validate_header(header, where: str) -> None:
    """Type and range of every header field a reader uses; TraceError (one line) otherwise."""
    if not isinstance(header, dict):
        raise TraceError(f"{where}: not an mcrr trace (its header is not a JSON object)")
    if header.get("format") != TRACE_FORMAT:
        raise TraceError(f"{where}: not an mcrr trace (format {header.get('format')!r}, expected {TRACE_FORMAT!r})")
    if header.get("version") != TRACE_VERSION:
        raise TraceError(
            f"{where}: trace format version {header.get('version')!r} is not supported "
            f"(this mcrr reads version {TRACE_VERSION}); replay the checkpoint again"
        )
    for key in REQUIRED_HEADER:
        if key not in header:
            raise TraceError(f"{where}: header field {key!r} missing")
    if header["status"] not in STATUSES:
        raise _fail(where, "status", " or ".join(map(repr, STATUSES)), header["status"])
    for key in ("checkpoint", "variant", "series", "task", "task_kind"):
        v = header[key]
        if not isinstance(v, str) or len(v) > LIMITS["text"]:
            raise _fail(where, key, f"a name of at most {LIMITS['text']} characters", v)
    _int(header, "seed", -(2**63), 2**63 - 1, where)
    _int(header, "episode", 0, 10**9, where)
    side = LIMITS["units_per_side"]
    N = _int(header, "n_agents", 1, side, where)
    M = _int(header, "n_enemies", 0, side, where)
    _int(header, "n_steps", 0, LIMITS["steps"], where)
    _int(header, "n_clusters", 1, N, where)  # k-means over N agents finds at most N roles
    if "length" in header:
        _int(header, "length", 0, LIMITS["steps"], where)
    if header["won"] is not None and not isinstance(header["won"], bool):
        raise _fail(where, "won", "true, false or null", header["won"])
    if header["return"] is not None and not _number(header["return"]):
        raise _fail(where, "return", "a finite number", header["return"])
    if header.get("gamma") is not None and not (_number(header["gamma"]) and 0.0 <= header["gamma"] <= 1.0):
        raise _fail(where, "gamma", "a number from 0 to 1", header["gamma"])
    if header.get("cluster_on") is not None and header["cluster_on"] not in CLUSTER_ON:
        raise _fail(where, "cluster_on", " or ".join(map(repr, CLUSTER_ON)), header["cluster_on"])
    if header.get("map") is not None:
        m = header["map"]
        if not isinstance(m, dict) or not isinstance(m.get("rules", "-"), str):
            raise _fail(where, "map", "an object with a text 'rules'", m)
    if header.get("unit_type_names") is not None:
        v = header["unit_type_names"]
        if (
            not isinstance(v, list)
            or len(v) > side
            or not all(isinstance(x, str) and len(x) <= LIMITS["text"] for x in v)
        ):
            raise _fail(where, "unit_type_names", "a list of unit type names", v)
    _names(header, "unit_names", N + M, where)
    _names(header, "mixer_token_names", 1 + N + M, where)
    ent = header["entity_names"]
    if not isinstance(ent, list) or len(ent) != N:
        raise TraceError(f"{where}: header entity_names must list {N - 1 + M} names for each of {N} agents")
    for i in range(N):
        if (
            not isinstance(ent[i], list)
            or len(ent[i]) != N - 1 + M
            or not all(isinstance(x, str) and len(x) <= LIMITS["text"] for x in ent[i])
        ):
            raise TraceError(f"{where}: header entity_names must list {N - 1 + M} names for each of {N} agents")


def _check_shapes(header: dict, shapes: dict[str, tuple], dtypes: dict[str, str], where: str) -> None:
    dims = _dims(header, shapes)
    bounds = {
        "A": (1, LIMITS["actions"]),
        "H": (0, LIMITS["embedding"]),
        "R": (0, LIMITS["embedding"]),
        "h": (1, LIMITS["heads"]),
    }
    for name, (dtype, spec) in ARRAY_SPECS.items():
        if name not in shapes:
            raise TraceError(f"{where}: array {name!r} missing")
        expected = tuple(dims[s] for s in spec)
        if dtypes[name] != dtype or tuple(shapes[name]) != expected:
            raise TraceError(
                f"{where}: array {name!r} is {dtypes[name]}{list(shapes[name])}, expected {dtype}{list(expected)}"
            )
    for letter, (lo, hi) in bounds.items():
        if not lo <= dims[letter] <= hi:
            raise TraceError(f"{where}: {ARRAY_LETTER_NAMES[letter]} size {dims[letter]} outside {lo}..{hi}")


ARRAY_LETTER_NAMES = {"A": "action", "H": "embedding", "R": "role", "h": "attention head"}


def validate_layout(header: dict, table: dict, table_bytes: int, file_size: int, where: str) -> None:
    """The safetensors array table (name -> dtype, shape, data_offsets; table_bytes long in the
    file) against the validated header's sizes, and the file size against the table: checked
    before any array is read."""
    shapes, dtypes, spans = {}, {}, []
    code_to_dtype = {v: k for k, v in SAFETENSORS_DTYPES.items()}
    for name, entry in table.items():
        if name == "__metadata__":
            continue
        try:
            shape = tuple(int(d) for d in entry["shape"])
            lo, hi = (int(o) for o in entry["data_offsets"])
            dtype = code_to_dtype.get(entry["dtype"], str(entry["dtype"]))
        except (KeyError, TypeError, ValueError):
            raise TraceError(f"{where}: damaged array table (entry {name[:60]!r})") from None
        shapes[name], dtypes[name] = shape, dtype
        spans.append((lo, hi, name))
    _check_shapes(header, shapes, dtypes, where)
    body = 0
    for lo, hi, name in sorted(spans):
        if lo != body or hi < lo:
            raise TraceError(f"{where}: damaged array table (array {name[:60]!r} at bytes {lo}..{hi})")
        if name in ARRAY_SPECS:
            need = int(np.prod(shapes[name], dtype=np.int64)) * np.dtype(dtypes[name]).itemsize
            if hi - lo != need:
                raise TraceError(f"{where}: array {name!r} holds {hi - lo} bytes, its shape needs {need}")
        body = hi
    expected = 8 + table_bytes + body
    if file_size != expected:
        what = "larger than" if file_size > expected else "truncated: smaller than"
        raise TraceError(f"{where}: {what} its header describes ({file_size} bytes, expected {expected})")


def validate(header: dict, arrays: dict[str, np.ndarray], where: str) -> None:
    """A whole trace: header fields, array dtypes and shapes, and the values the views use."""
    validate_header(header, where)
    _check_shapes(header, {k: v.shape for k, v in arrays.items()}, {k: str(v.dtype) for k, v in arrays.items()}, where)
    N, M = int(header["n_agents"]), int(header["n_enemies"])
    A = arrays["avail"].shape[-1]
    for name in FINITE_ARRAYS:
        if not np.isfinite(arrays[name]).all():
            raise TraceError(f"{where}: array {name!r} holds NaN or infinite values")
    ranges = {
        "unit_alive": (0, 1),
        "avail": (0, 1),
        "unit_team": (0, 1),
        "unit_target": (-1, N + M - 1),
        "action": (0, A - 1),
        "cluster_step": (-1, int(header["n_clusters"]) - 1),
        "cluster_episode": (-1, int(header["n_clusters"]) - 1),
        "unit_type": (0, 2**31 - 1),
    }
    for name, (lo, hi) in ranges.items():
        a = arrays[name]
        if a.size and (int(a.min()) < lo or int(a.max()) > hi):
            raise TraceError(
                f"{where}: array {name!r} holds values outside {lo}..{hi} (from {int(a.min())} to {int(a.max())})"
            )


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


def _read_header_bytes(data: bytes, where: str, file_size: int) -> dict:
    """data: the file's first bytes (at least its safetensors header). The header, validated
    with its array table against file_size; TraceError otherwise."""
    if len(data) < 8:
        raise TraceError(f"{where}: truncated (only {len(data)} bytes)")
    n = int.from_bytes(data[:8], "little")
    if n > LIMITS["table_bytes"]:
        raise TraceError(f"{where}: not an mcrr trace (a header of {n} bytes, at most {LIMITS['table_bytes']})")
    if n <= 0 or 8 + n > len(data):
        raise TraceError(f"{where}: truncated or not a safetensors file (header of {n} bytes, file {len(data)})")
    try:
        table = json.loads(data[8 : 8 + n])
        meta = table.get("__metadata__") or {}
        header = json.loads(meta[HEADER_KEY])
    except (ValueError, KeyError, TypeError, AttributeError):
        raise TraceError(f"{where}: not an mcrr trace (no {HEADER_KEY!r} header)") from None
    if not isinstance(table, dict):
        raise TraceError(f"{where}: not an mcrr trace (no {HEADER_KEY!r} header)")
    validate_header(header, where)
    validate_layout(header, table, n, file_size, where)
    return header


def _read_head(f, path: Path) -> tuple[bytes, int]:
    """From an open file: its first 8 bytes and safetensors header (at most
    LIMITS['table_bytes']), and its size."""
    try:
        size = os.fstat(f.fileno()).st_size
        head = f.read(8)
        n = int.from_bytes(head, "little") if len(head) == 8 else 0
        return head + f.read(min(n, LIMITS["table_bytes"])), size
    except OSError as e:
        raise TraceError(f"{path}: cannot read ({e.strerror})") from None


def _open(path: Path):
    try:
        return open(path, "rb")
    except OSError as e:
        raise TraceError(f"{path}: cannot read ({e.strerror})") from None


def read_header(path: str | Path) -> dict:
    """Header only (cheap: reads the first bytes), validated field by field and against the
    array table and the file size (validate_header, validate_layout)."""
    path = Path(path)
    with _open(path) as f:
        data, size = _read_head(f, path)
    return _read_header_bytes(data, str(path), size)


def load_trace(path: str | Path) -> Trace:
    """The whole trace; its header and layout are checked before the arrays are read, so a
    file larger than its header describes (or beyond LIMITS['file_bytes']) is never loaded.
    One open file throughout: a live trace replaced meanwhile is read as one version."""
    path = Path(path)
    with _open(path) as f:
        head, size = _read_head(f, path)
        if size > LIMITS["file_bytes"]:
            raise TraceError(f"{path}: {size} bytes, more than a trace may hold ({LIMITS['file_bytes']})")
        header = _read_header_bytes(head, str(path), size)
        try:
            f.seek(0)
            data = f.read()
        except OSError as e:
            raise TraceError(f"{path}: cannot read ({e.strerror})") from None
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
