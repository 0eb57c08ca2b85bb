"""Generic serialisation of run state without pickle: JSON data with exact types where they
matter (tuples, numpy arrays), tensors as safetensors bytes, optimiser state dicts as tensors +
JSON metadata, RNG states as JSON. checkpoint.py builds the checkpoint format on top of it.

Every problem is a :class:`CheckpointError` (a ``ValueError``) whose message is one line naming
the file or field and what was expected. Loaded tensors are checked: a tensor of floating
dtype holding NaN or an infinity is refused, and weights copied into a module must have the
module's dtype and stay below WEIGHT_LIMIT in magnitude.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from mcrr_core import atomic_io

__all__ = [
    "CheckpointError",
    "WEIGHT_LIMIT",
    "json_bytes",
    "parse_json",
    "tensor_bytes",
    "parse_tensors",
    "collect_weights",
    "weights_under",
    "load_weights_into",
    "flatten_optimizer_state",
    "unflatten_optimizer_state",
    "capture_rng_state",
    "restore_rng_state",
    "finite_or_none",
]

WEIGHTS = "weights.safetensors"
OPTIMIZER_TENSORS = "optimizer.safetensors"
OPTIMIZER_META = "optimizer.json"
TRAIN_STATE = "train_state.json"
# No trained network has a weight this large; products of such weights overflow float32
# (max 3.4e38) within a few layers, so the forward pass would return inf or NaN.
WEIGHT_LIMIT = 1e6


class CheckpointError(ValueError):
    """A checkpoint could not be saved or loaded. ``str()`` is always a single line."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def _short(exc: BaseException) -> str:
    """One-line description of an underlying exception, for embedding in messages."""
    text = " ".join(str(exc).split())
    if len(text) > 200:
        text = text[:197] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _name_list(names: list[str], limit: int = 8) -> str:
    """``[a, b, c, ... (+N more)]`` for error messages."""
    shown = ", ".join(names[:limit])
    more = f", ... (+{len(names) - limit} more)" if len(names) > limit else ""
    return f"[{shown}{more}]"


# --------------------------------------------------------------------------------------------
# JSON conversion. The checkpoint's JSON files hold plain JSON data (tuples become lists,
# numpy scalars/arrays become numbers/lists). Where the exact Python type matters -- RNG
# states and optimiser hyper-parameters such as Adam's ``betas`` tuple -- values are tagged
# so that :func:`_decode` restores them exactly; those parts are produced already tagged by
# :func:`capture_rng_state` and :func:`flatten_optimizer_state`.
# --------------------------------------------------------------------------------------------

_TUPLE_TAG = "__tuple__"
_NDARRAY_TAG = "__ndarray__"


def _encode(obj: Any, where: str, *, tagged: bool = False) -> Any:
    """JSON data for ``obj``; with ``tagged``, :func:`_decode` maps it back to an equal object.

    Raises :class:`CheckpointError` naming ``where`` for values JSON cannot hold (non-finite
    floats, non-string dict keys, arbitrary objects). Pure JSON data is returned unchanged.
    """
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise CheckpointError(f"{where}: non-finite float {obj!r} cannot be stored in JSON")
        return obj
    if isinstance(obj, np.generic):
        return _encode(obj.item(), where, tagged=tagged)
    if isinstance(obj, np.ndarray):
        if not tagged:
            return _encode(obj.tolist(), where)
        return {_NDARRAY_TAG: obj.tolist(), "dtype": obj.dtype.str, "shape": list(obj.shape)}
    if isinstance(obj, (list, tuple)):
        items = [_encode(v, f"{where}[{i}]", tagged=tagged) for i, v in enumerate(obj)]
        return {_TUPLE_TAG: items} if tagged and isinstance(obj, tuple) else items
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise CheckpointError(f"{where}: dict key {key!r} is not a string")
            out[key] = _encode(value, f"{where}.{key}", tagged=tagged)
        return out
    raise CheckpointError(f"{where}: value of type {type(obj).__name__} is not JSON-serialisable")


def _decode(obj: Any) -> Any:
    """Inverse of :func:`_encode`."""
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    if isinstance(obj, dict):
        if _TUPLE_TAG in obj and len(obj) == 1:
            return tuple(_decode(v) for v in obj[_TUPLE_TAG])
        if _NDARRAY_TAG in obj and set(obj) == {_NDARRAY_TAG, "dtype", "shape"}:
            return np.array(obj[_NDARRAY_TAG], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"])
        return {k: _decode(v) for k, v in obj.items()}
    return obj


def json_bytes(obj: Any, name: str) -> bytes:
    """Canonical JSON bytes of ``obj`` (made plain JSON by :func:`_encode`) for file ``name``."""
    try:
        return atomic_io.dumps_json(_encode(obj, name)).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{name}: not JSON-serialisable ({_short(exc)})") from exc


# --------------------------------------------------------------------------------------------
# Tensors
# --------------------------------------------------------------------------------------------


def tensor_bytes(tensors: Mapping[str, torch.Tensor], name: str) -> bytes:
    """safetensors bytes of a ``name -> tensor`` mapping (moved to CPU, contiguous).

    Tensors sharing storage (tied weights, views) are copied, since safetensors refuses
    aliased tensors.
    """
    if not isinstance(tensors, Mapping):
        raise CheckpointError(f"{name}: expected a dict of name -> tensor, got {type(tensors).__name__}")
    prepared: dict[str, torch.Tensor] = {}
    seen_storage: set[int] = set()
    for key, tensor in tensors.items():
        if not isinstance(key, str):
            raise CheckpointError(f"{name}: tensor name {key!r} is not a string")
        if not isinstance(tensor, torch.Tensor):
            raise CheckpointError(f"{name}: entry {key!r} is a {type(tensor).__name__}, expected a torch.Tensor")
        if tensor.layout != torch.strided:
            raise CheckpointError(f"{name}: entry {key!r} has layout {tensor.layout}, expected a dense tensor")
        t = tensor.detach().cpu().contiguous()
        ptr = t.untyped_storage().data_ptr()
        if t.numel() and ptr in seen_storage:
            t = t.clone()
        seen_storage.add(t.untyped_storage().data_ptr())
        prepared[key] = t
    try:
        return st_save(prepared)
    except Exception as exc:  # safetensors raises assorted types (unsupported dtype, ...)
        raise CheckpointError(f"{name}: could not serialise tensors ({_short(exc)})") from exc


def collect_weights(target: torch.nn.Module | Mapping[str, torch.nn.Module]) -> dict[str, torch.Tensor]:
    """State of a module, or of a ``{name: module}`` dict (keys prefixed ``"name."``).

    The counterpart of :func:`load_weights_into`; pass the result as ``weights=``.
    """
    if isinstance(target, torch.nn.Module):
        return {k: v.detach() for k, v in target.state_dict().items()}
    out: dict[str, torch.Tensor] = {}
    for prefix, module in target.items():
        for key, value in module.state_dict().items():
            out[f"{prefix}.{key}"] = value.detach()
    return out


def weights_under(weights: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """The group of ``weights`` saved under ``prefix`` ("model", "target", ...), prefix removed."""
    head = prefix + "."
    return {k[len(head) :]: v for k, v in weights.items() if k.startswith(head)}


def load_weights_into(
    target: torch.nn.Module | Mapping[str, torch.nn.Module], weights: Mapping[str, torch.Tensor], strict: bool = True
) -> tuple[list[str], list[str]]:
    """Copy ``weights`` into a module, or a ``{name: module}`` dict (keys ``"name.<param>"``).

    Shape mismatches are always an error; missing/unexpected keys are errors when ``strict``
    and are returned as ``(missing, unexpected)`` otherwise. Nothing is modified unless the
    check passes. Raises :class:`CheckpointError` naming the offending keys.
    """
    modules = {"": target} if isinstance(target, torch.nn.Module) else dict(target)
    expected: dict[str, tuple[str, str, torch.Tensor]] = {}  # full key -> (module, key, value)
    for prefix, module in modules.items():
        for key, value in module.state_dict().items():
            expected[f"{prefix}.{key}" if prefix else key] = (prefix, key, value)

    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    mis_shaped = [
        f"{k}: checkpoint {tuple(weights[k].shape)} vs model {tuple(expected[k][2].shape)}"
        for k in sorted(set(expected) & set(weights))
        if tuple(weights[k].shape) != tuple(expected[k][2].shape)
    ]
    common = sorted(set(expected) & set(weights))
    mis_typed = [
        f"{k}: checkpoint {weights[k].dtype} vs model {expected[k][2].dtype}"
        for k in common
        if weights[k].dtype != expected[k][2].dtype
    ]
    too_large = [
        f"{k}: |w| up to {float(weights[k].abs().max()):.3g}"
        for k in common
        if weights[k].is_floating_point()
        and weights[k].numel()
        and not mis_typed
        and float(weights[k].abs().max()) > WEIGHT_LIMIT
    ]
    problems = []
    if strict and missing:
        problems.append(f"missing keys {_name_list(missing)}")
    if strict and unexpected:
        problems.append(f"unexpected keys {_name_list(unexpected)}")
    if mis_shaped:
        problems.append(f"shape mismatch {_name_list(mis_shaped, 4)}")
    if mis_typed:
        problems.append(f"dtype mismatch {_name_list(mis_typed, 4)}")
    if too_large and not mis_shaped:
        problems.append(f"weights above {WEIGHT_LIMIT:g} in magnitude {_name_list(too_large, 4)}")
    if problems:
        raise CheckpointError(f"{WEIGHTS} does not match the model: " + "; ".join(problems))

    per_module: dict[str, dict[str, torch.Tensor]] = {p: {} for p in modules}
    for full_key, (prefix, key, _value) in expected.items():
        if full_key in weights:
            per_module[prefix][key] = weights[full_key]
    for prefix, module in modules.items():
        module.load_state_dict(per_module[prefix], strict=strict)
    return missing, unexpected


# --------------------------------------------------------------------------------------------
# Optimiser state <-> (tensors, JSON metadata)
# --------------------------------------------------------------------------------------------


def _is_optimizer_state_dict(obj: Any) -> bool:
    return isinstance(obj, Mapping) and set(obj) == {"state", "param_groups"}


def flatten_optimizer_state(state: Mapping[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split optimiser state into safetensors-ready tensors and JSON metadata.

    ``state`` is one ``torch.optim.Optimizer.state_dict()`` or a ``{name: state_dict}``
    mapping (several optimisers). Tensor entries of the per-parameter state (Adam's
    ``exp_avg``, ``exp_avg_sq``, ``step``, ...) become tensors named
    ``"<name>/<param id>/<entry>"``; everything else (hyper-parameters, non-tensor entries)
    goes into the metadata with exact types. :func:`unflatten_optimizer_state` inverts it.
    """
    single = _is_optimizer_state_dict(state)
    named = {"default": state} if single else state
    tensors: dict[str, torch.Tensor] = {}
    meta: dict[str, Any] = {"layout": "single" if single else "named", "optimizers": {}}
    for name, sd in named.items():
        if not isinstance(name, str) or "/" in name or not _is_optimizer_state_dict(sd):
            raise CheckpointError(
                f"optimizer_state[{name!r}]: expected a torch optimizer state_dict (keys "
                "'state' and 'param_groups') or a dict of name -> state_dict"
            )
        where = f"{OPTIMIZER_META}.{name}"
        entries = []
        for param_id, param_state in sd["state"].items():
            tensor_keys, values = [], {}
            for key, value in param_state.items():
                if isinstance(value, torch.Tensor):
                    tensors[f"{name}/{param_id}/{key}"] = value
                    tensor_keys.append(key)
                else:
                    values[key] = _encode(value, f"{where}.state.{param_id}.{key}", tagged=True)
            # A list of pairs keeps the parameter ids' type (int for torch optimisers).
            entries.append([_encode(param_id, where, tagged=True), {"tensors": tensor_keys, "values": values}])
        meta["optimizers"][name] = {
            "state": entries,
            "param_groups": _encode(list(sd["param_groups"]), f"{where}.param_groups", tagged=True),
        }
    return tensors, meta


def unflatten_optimizer_state(tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> dict[str, Any]:
    """Rebuild what :func:`flatten_optimizer_state` was given (load it with
    ``optimizer.load_state_dict``)."""
    try:
        named = {}
        for name, opt_meta in meta["optimizers"].items():
            state = {}
            for param_id, entry in opt_meta["state"]:
                param_id = _decode(param_id)
                param_state = {k: _decode(v) for k, v in entry["values"].items()}
                for key in entry["tensors"]:
                    param_state[key] = tensors[f"{name}/{param_id}/{key}"]
                state[param_id] = param_state
            named[name] = {"state": state, "param_groups": _decode(opt_meta["param_groups"])}
        return named["default"] if meta["layout"] == "single" else named
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"{OPTIMIZER_META}: does not match {OPTIMIZER_TENSORS} or is malformed ({_short(exc)})"
        ) from exc


# --------------------------------------------------------------------------------------------
# RNG state (python random, numpy, torch) as JSON data
# --------------------------------------------------------------------------------------------


def capture_rng_state(np_generators: Mapping[str, np.random.Generator] | None = None) -> dict[str, Any]:
    """JSON-serialisable state of every RNG a run uses; store it in ``train_state``.

    Covers python ``random``, numpy's global ``np.random`` state, the given numpy
    ``Generator`` objects (by name), torch's CPU generator and, if CUDA is initialised, the
    CUDA generators. Restore with :func:`restore_rng_state`.
    """
    state = {
        "python": _encode(random.getstate(), "rng.python", tagged=True),
        "numpy": _encode(np.random.get_state(legacy=False), "rng.numpy", tagged=True),
        "numpy_generators": {
            name: _encode(gen.bit_generator.state, f"rng.numpy.{name}", tagged=True)
            for name, gen in (np_generators or {}).items()
        },
        "torch": torch.get_rng_state().tolist(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["torch_cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return state


def restore_rng_state(state: Mapping[str, Any], np_generators: Mapping[str, np.random.Generator] | None = None) -> None:
    """Put every RNG back into the state recorded by :func:`capture_rng_state`.

    ``np_generators`` are updated in place; each must have been captured under its name.
    """
    try:
        random.setstate(_decode(state["python"]))
        np.random.set_state(_decode(state["numpy"]))
        for name, gen in (np_generators or {}).items():
            gen.bit_generator.state = _decode(state["numpy_generators"][name])
        torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
        if "torch_cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["torch_cuda"]])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{TRAIN_STATE}: RNG state is malformed or incomplete ({_short(exc)})") from exc


def parse_json(data: bytes, name: str) -> Any:
    try:
        return json.loads(data)
    except ValueError as exc:
        raise CheckpointError(f"{name}: not valid JSON ({_short(exc)})") from exc


def parse_tensors(data: bytes, name: str) -> dict[str, torch.Tensor]:
    """The tensors of safetensors bytes; a floating tensor holding NaN or an infinity is refused."""
    try:
        tensors = st_load(data)
    except Exception as exc:  # safetensors raises its own error types
        raise CheckpointError(f"{name}: not a valid safetensors file ({_short(exc)})") from exc
    for key, t in tensors.items():
        if (t.is_floating_point() or t.is_complex()) and t.numel() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(
                f"{name}: tensor {key!r} holds {bad} non-finite value(s) (NaN or inf); expected finite numbers"
            )
    return tensors


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float replaced by None, for standard JSON output
    (``json.dumps(..., allow_nan=False)``): a value that could not be computed reads as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.floating):
        return finite_or_none(float(obj))
    if isinstance(obj, Mapping):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj
