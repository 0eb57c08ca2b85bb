"""Checkpoints: a verified, atomically written directory of safetensors + JSON files.

Layout of a checkpoint directory (format ``mcrr-checkpoint``, version 1)::

    config.json             caller's dict: everything needed to rebuild networks + task series
    weights.safetensors     model state, name -> tensor
    task_reps.json          {task: {"z": [...], "weights": {source: w} | null,
                                    "kind": "source" | "fitted"}}
    provenance.json         code version, git commit, command, seeds, steps, times, evaluation
    train_state.json        (optional) step counters, RNG states, ... (JSON only)
    optimizer.safetensors   (optional) tensors of the optimiser state dict(s)
    optimizer.json          (optional) the rest of the optimiser state dict(s)
    <group>.safetensors     (optional) extra named tensor groups, e.g. buffers.safetensors
    metrics.jsonl           (optional) copy of the run's metric log at save time
    manifest.json           written last: format name/version, sha256 + size of every file

Nothing is ever pickled: tensors go through ``safetensors.torch.save/load`` (bytes API) and
everything else is JSON, so loading a checkpoint cannot execute code.
The generic part of that (tagged JSON, tensor bytes, optimiser and RNG state, copying weights
into modules) is :mod:`mcrr_core.serialization`; this module is the directory format on top.

:func:`save_checkpoint` serialises everything in memory first, writes the files into a
temporary sibling ``<path>.tmp-XXXX``, fsyncs, then swaps it in with
:func:`mcrr_core.atomic_io.replace_dir_atomic`; the previous checkpoint survives a failure
(full disk, crash) at any step. :func:`load_checkpoint` verifies the manifest, sizes and
checksums before parsing. Every problem is reported as a :class:`CheckpointError` whose
message is one line naming the file/field and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mcrr_core import __version__, atomic_io

# generic serialisation, re-exported: checkpoint users need only this module
from mcrr_core.serialization import (
    CheckpointError,
    _name_list,
    _short,
    capture_rng_state,
    collect_weights,
    flatten_optimizer_state,
    json_bytes,
    load_weights_into,
    parse_json,
    parse_tensors,
    restore_rng_state,
    tensor_bytes,
    unflatten_optimizer_state,
    weights_under,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "CheckpointError",
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "collect_weights",
    "load_weights_into",
    "weights_under",
    "flatten_optimizer_state",
    "unflatten_optimizer_state",
    "capture_rng_state",
    "restore_rng_state",
    "make_provenance",
    "git_info",
]

FORMAT_NAME = "mcrr-checkpoint"
FORMAT_VERSION = 1

MANIFEST = "manifest.json"
CONFIG = "config.json"
WEIGHTS = "weights.safetensors"
TASK_REPS = "task_reps.json"
PROVENANCE = "provenance.json"
TRAIN_STATE = "train_state.json"
OPTIMIZER_TENSORS = "optimizer.safetensors"
OPTIMIZER_META = "optimizer.json"
METRICS = "metrics.jsonl"

REQUIRED_FILES = (CONFIG, WEIGHTS, TASK_REPS, PROVENANCE)
RESERVED_GROUPS = {"weights", "optimizer", "manifest", "config", "task_reps", "provenance", "train_state", "metrics"}
_GROUP_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
TASK_KINDS = ("source", "fitted")


@dataclass
class Checkpoint:
    """Everything :func:`load_checkpoint` read from a checkpoint directory."""

    path: Path
    config: dict[str, Any]
    weights: dict[str, torch.Tensor]
    task_reps: dict[str, dict[str, Any]]
    provenance: dict[str, Any]
    train_state: dict[str, Any] | None = None
    # Same shape as given to save_checkpoint: one torch state dict, or {name: state dict}.
    optimizer_state: dict[str, Any] | None = None
    extra_tensors: dict[str, dict[str, torch.Tensor]] = field(default_factory=dict)
    metrics: list[Any] | None = None
    manifest: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Provenance
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def git_info() -> dict[str, Any]:
    """``{"git_commit": sha | None, "git_dirty": bool | None}`` of the code's repository.

    Cached: it describes the code this process imported, which does not change under it.
    """
    repo = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, timeout=10, check=True)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip()

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"git_commit": commit or None, "git_dirty": None if status is None else bool(status)}


def make_provenance(
    *,
    seeds: Any,
    steps: Mapping[str, int] | int,
    wall_time_s: float,
    cpu_time_s: float,
    evaluation: Any = None,
    command: list[str] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """Provenance record: code version, git commit, command line, seeds, steps, times, results.

    Measure ``wall_time_s`` with ``time.perf_counter()`` and ``cpu_time_s`` with
    ``time.process_time()`` from the start of the run. ``extra`` keys are kept as given.
    """
    return {
        "code_version": __version__,
        **git_info(),
        "command": list(sys.argv if command is None else command),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "seeds": seeds,
        "steps": steps,
        "wall_time_s": float(wall_time_s),
        "cpu_time_s": float(cpu_time_s),
        "evaluation": evaluation,
        "saved_unix": time.time(),
        **extra,
    }


# --------------------------------------------------------------------------------------------
# Validation of JSON parts
# --------------------------------------------------------------------------------------------


def _float_list(value: Any, where: str) -> list[float]:
    """A finite 1-D vector (list, tuple, numpy array or tensor) as a list of floats."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        arr = None if isinstance(value, (str, bytes)) else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise CheckpointError(f"{where}: expected a non-empty 1-D list of finite numbers")
    return [float(x) for x in arr]


def _check_task_reps(task_reps: Any) -> dict[str, dict[str, Any]]:
    """Validate and normalise ``task_reps`` (see the module docstring for the layout).

    Rules: every ``z`` has the same length; a ``source`` task has ``weights: null``; a
    ``fitted`` task has transfer weights over source tasks of this checkpoint. Extra keys in
    an entry (e.g. a fit loss) are kept.
    """
    if not isinstance(task_reps, Mapping):
        raise CheckpointError(f"{TASK_REPS}: expected a dict of task name -> entry")
    out: dict[str, dict[str, Any]] = {}
    for task, entry in task_reps.items():
        where = f"{TASK_REPS}[{task!r}]"
        if not isinstance(task, str) or not isinstance(entry, Mapping):
            raise CheckpointError(f"{where}: expected a string task name mapping to a dict")
        if entry.get("kind") not in TASK_KINDS:
            raise CheckpointError(f"{where}.kind: expected one of {TASK_KINDS}, got {entry.get('kind')!r}")
        norm = dict(entry)
        norm["z"] = _float_list(entry.get("z"), f"{where}.z")
        weights = entry.get("weights")
        if entry["kind"] == "source":
            if weights is not None:
                raise CheckpointError(f"{where}.weights: expected null for a source task")
        else:
            if not isinstance(weights, Mapping) or not weights:
                raise CheckpointError(f"{where}.weights: expected a dict of source task -> weight for a fitted task")
            norm["weights"] = dict(zip(weights, _float_list(list(weights.values()), f"{where}.weights")))
        out[task] = norm
    dims = {len(e["z"]) for e in out.values()}
    if len(dims) > 1:
        raise CheckpointError(f"{TASK_REPS}: all z must have the same length, found {sorted(dims)}")
    sources = {t for t, e in out.items() if e["kind"] == "source"}
    for task, entry in out.items():
        unknown = sorted(set(entry["weights"] or ()) - sources)
        if unknown:
            raise CheckpointError(
                f"{TASK_REPS}[{task!r}].weights: {_name_list(unknown)} are not source tasks of this checkpoint"
            )
    return out


def _require_dict(value: Any, name: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise CheckpointError(f"{name}: expected a JSON object (dict), got {type(value).__name__}")
    return dict(value)


# --------------------------------------------------------------------------------------------
# Save
# --------------------------------------------------------------------------------------------


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _is_checkpoint_dir(path: Path) -> bool:
    """True if ``path`` has a manifest naming our format (however damaged the rest is)."""
    try:
        return json.loads((path / MANIFEST).read_bytes()).get("format") == FORMAT_NAME
    except (OSError, ValueError, AttributeError):
        return False


def save_checkpoint(
    path: str | Path,
    *,
    config: Mapping[str, Any],
    weights: Mapping[str, torch.Tensor],
    task_reps: Mapping[str, Any],
    train_state: Mapping[str, Any] | None = None,
    optimizer_state: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any],
    extra_tensors: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    metrics_jsonl: str | Path | bytes | None = None,
) -> Path:
    """Write a checkpoint directory at ``path``, replacing any previous checkpoint atomically.

    * ``config``: JSON dict to rebuild the networks and the task series.
    * ``weights``: ``name -> tensor`` (see :func:`collect_weights`).
    * ``task_reps``: ``{task: {"z": vector, "weights": {source: w} | None, "kind": ...}}``;
      vectors may be lists, numpy arrays or tensors.
    * ``train_state``: JSON dict (step counters, :func:`capture_rng_state`, ...); tuples and
      numpy arrays inside are stored exactly.
    * ``optimizer_state``: ``optimizer.state_dict()`` or ``{name: state_dict}``.
    * ``provenance``: dict, ideally from :func:`make_provenance`; ``code_version``,
      ``git_commit`` and ``command`` are filled in when absent.
    * ``extra_tensors``: ``{group: {name: tensor}}``, each stored as ``<group>.safetensors``.
    * ``metrics_jsonl``: path of the run's metric log, copied in as ``metrics.jsonl`` (or its bytes).

    A symlink ``path`` stays a link and its target is replaced. Leftovers of earlier saves
    that were killed (``<path>.tmp-*``) are removed. Refuses to replace an existing directory
    that is not an mcrr checkpoint. On failure the
    previous checkpoint is untouched and no temporary directory is left; raises
    :class:`CheckpointError` (chained to the ``OSError`` for disk errors).
    """
    path = atomic_io.write_target(path)  # through a symlink: update its target

    # 1. Serialise everything in memory, so bad input fails before the disk is touched.
    provenance = _require_dict(provenance, PROVENANCE)
    provenance.setdefault("code_version", __version__)
    provenance.setdefault("git_commit", git_info()["git_commit"])
    provenance.setdefault("command", list(sys.argv))
    files: dict[str, bytes] = {
        CONFIG: json_bytes(_require_dict(config, CONFIG), CONFIG),
        WEIGHTS: tensor_bytes(weights, WEIGHTS),
        TASK_REPS: json_bytes(_check_task_reps(task_reps), TASK_REPS),
        PROVENANCE: json_bytes(provenance, PROVENANCE),
    }
    if train_state is not None:
        files[TRAIN_STATE] = json_bytes(_require_dict(train_state, TRAIN_STATE), TRAIN_STATE)
    if optimizer_state is not None:
        opt_tensors, opt_meta = flatten_optimizer_state(optimizer_state)
        files[OPTIMIZER_TENSORS] = tensor_bytes(opt_tensors, OPTIMIZER_TENSORS)
        files[OPTIMIZER_META] = json_bytes(opt_meta, OPTIMIZER_META)
    groups = sorted(extra_tensors or {})
    for group in groups:
        if not isinstance(group, str) or not _GROUP_RE.match(group) or group in RESERVED_GROUPS:
            raise CheckpointError(
                f"extra_tensors: group name {group!r} must match "
                f"{_GROUP_RE.pattern} and not be one of {sorted(RESERVED_GROUPS)}"
            )
        files[f"{group}.safetensors"] = tensor_bytes(extra_tensors[group], f"{group}.safetensors")
    if isinstance(metrics_jsonl, bytes):
        files[METRICS] = metrics_jsonl
    elif metrics_jsonl is not None:
        try:
            files[METRICS] = Path(metrics_jsonl).read_bytes()
        except OSError as exc:
            raise CheckpointError(f"metrics_jsonl: cannot read {metrics_jsonl} ({_short(exc)})") from exc
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "mcrr_version": __version__,
        "created_unix": time.time(),
        "tensor_groups": groups,
        "files": {name: {"sha256": _sha256(data), "size": len(data)} for name, data in sorted(files.items())},
    }
    files[MANIFEST] = json_bytes(manifest, MANIFEST)  # last key -> written last

    # 2. Write into a temporary sibling directory and swap it in.
    try:
        atomic_io.recover_interrupted_replace(path)
        if path.exists() and not (path.is_dir() and _is_checkpoint_dir(path)):
            if not path.is_dir() or any(path.iterdir()):
                raise CheckpointError(
                    f"refusing to overwrite {path}: it exists and is not an mcrr checkpoint (no valid manifest.json)"
                )
        atomic_io.remove_stale_temps(path)
        tmp = atomic_io.make_tmp_dir(path)
    except OSError as exc:
        raise CheckpointError(f"could not save checkpoint {path}: {_short(exc)}") from exc
    try:
        for name, data in files.items():
            atomic_io.write_new_file(tmp / name, data)
        atomic_io.replace_dir_atomic(tmp, path)
    except OSError as exc:
        raise CheckpointError(f"could not save checkpoint {path} (the previous one, if any, is intact): {exc}") from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # gone already after a successful swap
    return path


# --------------------------------------------------------------------------------------------
# Load
# --------------------------------------------------------------------------------------------


def _read_manifest(path: Path) -> dict[str, Any]:
    """Read and validate ``manifest.json`` (format, version, file table)."""
    where = path / MANIFEST
    try:
        raw = where.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path} is not an mcrr checkpoint: {MANIFEST} is missing") from None
    except OSError as exc:
        raise CheckpointError(f"{where}: cannot read ({_short(exc)})") from exc
    try:
        manifest = json.loads(raw)
    except ValueError as exc:
        raise CheckpointError(f"{where}: not valid JSON ({_short(exc)})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise CheckpointError(
            f"{path} is not an mcrr checkpoint: {MANIFEST} format is {found!r}, expected {FORMAT_NAME!r}"
        )
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{where}: unsupported format_version {version!r}, expected "
            f"{FORMAT_VERSION} (written by mcrr "
            f"{manifest.get('mcrr_version', '?')}, this is mcrr {__version__})"
        )
    table = manifest.get("files")
    if not isinstance(table, dict):
        raise CheckpointError(f"{where}: 'files' must be a dict of file name -> sha256/size")
    for name, entry in table.items():
        if not isinstance(name, str) or name in ("", ".", "..", MANIFEST) or "/" in name or "\\" in name:
            raise CheckpointError(f"{where}: invalid file name {name!r} in 'files'")
        if (
            not isinstance(entry, dict)
            or not isinstance(entry.get("size"), int)
            or not _SHA256_RE.match(str(entry.get("sha256")))
        ):
            raise CheckpointError(f"{where}: entry for {name} needs an int 'size' and a hex 'sha256'")
    missing = [name for name in REQUIRED_FILES if name not in table]
    if (OPTIMIZER_TENSORS in table) != (OPTIMIZER_META in table):
        missing.append(OPTIMIZER_META if OPTIMIZER_TENSORS in table else OPTIMIZER_TENSORS)
    groups = manifest.get("tensor_groups", [])
    if not isinstance(groups, list) or not all(isinstance(g, str) for g in groups):
        raise CheckpointError(f"{where}: 'tensor_groups' must be a list of names")
    missing += [f"{g}.safetensors" for g in groups if f"{g}.safetensors" not in table]
    if missing:
        raise CheckpointError(f"{where}: does not list required file(s) {_name_list(missing)}")
    return manifest


def _read_verified(path: Path, name: str, entry: Mapping[str, Any]) -> bytes:
    """Bytes of ``path/name`` after checking size and sha256 against the manifest."""
    try:
        data = (path / name).read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{name} is missing from checkpoint {path} (listed in {MANIFEST})") from None
    except OSError as exc:
        raise CheckpointError(f"{name}: cannot read ({_short(exc)})") from exc
    if len(data) != entry["size"]:
        raise CheckpointError(f"{name} is truncated or damaged: {len(data)} bytes, {MANIFEST} says {entry['size']}")
    digest = _sha256(data)
    if digest != entry["sha256"]:
        raise CheckpointError(
            f"{name} is damaged: sha256 {digest[:16]}... does not match {MANIFEST} ({entry['sha256'][:16]}...)"
        )
    return data


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read and verify the checkpoint directory ``path``.

    Checks that the directory and ``manifest.json`` exist, that the format name and version
    match, that every listed file is present with the recorded size and sha256, and that every
    file parses. If ``path`` is missing because a save was interrupted mid-swap (possible only
    on filesystems without an atomic directory exchange), the previous checkpoint is restored
    first. Tensors are loaded on the CPU.
    """
    path = Path(path)
    try:
        atomic_io.recover_interrupted_replace(path)
    except OSError as exc:
        raise CheckpointError(str(exc)) from exc
    if not path.exists():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    if not path.is_dir():
        raise CheckpointError(f"{path} is not an mcrr checkpoint: not a directory")
    manifest = _read_manifest(path)
    table = manifest["files"]
    raw = {name: _read_verified(path, name, entry) for name, entry in table.items()}

    def json_file(name: str) -> Any:
        return parse_json(raw[name], name) if name in raw else None

    optimizer_state = None
    if OPTIMIZER_TENSORS in raw:
        optimizer_state = unflatten_optimizer_state(
            parse_tensors(raw[OPTIMIZER_TENSORS], str(path / OPTIMIZER_TENSORS)),
            _require_dict(parse_json(raw[OPTIMIZER_META], OPTIMIZER_META), OPTIMIZER_META),
        )
    train_state = json_file(TRAIN_STATE)
    return Checkpoint(
        path=path,
        config=_require_dict(json_file(CONFIG), CONFIG),
        weights=parse_tensors(raw[WEIGHTS], str(path / WEIGHTS)),
        task_reps=_check_task_reps(json_file(TASK_REPS)),
        provenance=_require_dict(json_file(PROVENANCE), PROVENANCE),
        train_state=None if train_state is None else _require_dict(train_state, TRAIN_STATE),
        optimizer_state=optimizer_state,
        extra_tensors={
            g: parse_tensors(raw[f"{g}.safetensors"], str(path / f"{g}.safetensors"))
            for g in manifest.get("tensor_groups", [])
        },
        metrics=atomic_io.parse_jsonl(raw[METRICS]) if METRICS in raw else None,
        manifest=manifest,
    )
