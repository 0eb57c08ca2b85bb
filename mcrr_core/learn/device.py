"""Where the networks run: `--device auto|cpu|cuda[:N]`.

A runtime setting, like the thread count: it is not part of a run's config (a run resumed on
another device goes on from the same state). The simulator, the replay buffers and every
checkpoint stay on the CPU; the networks, each sampled batch and the losses live on the device.
Collection moves one observation batch to the device per simulator step and the actions back;
an update moves its sampled batch once. On the CPU every move is a no-op, so a CPU run is the
same computation as one that names no device.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported where a device is resolved: `mcrr --help` stays quick
    import torch

DEVICE_CHOICES = "auto, cpu, cuda or cuda:N"
_DEVICE_RE = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


class DeviceError(ValueError):
    """A --device string that is malformed or names a device this machine lacks."""


def parse_device(text: str) -> str:
    """Validate a --device string; returns it lower-cased (auto, cpu, cuda, cuda:N)."""
    value = str(text).strip().lower()
    if not _DEVICE_RE.match(value):
        raise DeviceError(f"--device {text!r}: expected {DEVICE_CHOICES}")
    return value


def resolve_device(text: str | None = None) -> torch.device:
    """The torch device of a --device string (None: the CPU). auto: cuda when CUDA is
    available, else cpu. cuda without CUDA, or a cuda:N past the GPUs present, is a DeviceError."""
    import torch

    if text is None:
        return torch.device("cpu")
    value = parse_device(text)
    if value == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if value == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise DeviceError(
            f"--device {value}: CUDA is not available on this machine "
            f"(torch {torch.__version__}); use --device cpu or auto"
        )
    index = int(value.split(":")[1]) if ":" in value else 0
    if index >= torch.cuda.device_count():
        raise DeviceError(
            f"--device {value}: this machine has {torch.cuda.device_count()} CUDA "
            f"device(s), 0 to {torch.cuda.device_count() - 1}"
        )
    return torch.device("cuda", index)


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of a module's parameters (the CPU for a module without any)."""
    for p in module.parameters():
        return p.device
    import torch

    return torch.device("cpu")


def to_device(tensors: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Each tensor of a dict on ``device`` (the same tensor objects where they are there already)."""
    return {k: v.to(device) for k, v in tensors.items()}


def _device_argument(text: str) -> str:
    import argparse

    try:
        return parse_device(text)
    except DeviceError as e:
        raise argparse.ArgumentTypeError(f"expected {DEVICE_CHOICES}, got {text!r}") from e


def add_device_argument(parser) -> None:
    """`--device auto|cpu|cuda[:N]` on an argparse parser (default: the CPU, as without it)."""
    parser.add_argument(
        "--device",
        type=_device_argument,
        metavar="auto|cpu|cuda[:N]",
        help="where the networks, sampled batches and losses run (default cpu; auto: "
        "cuda when available); the simulator and replay buffers stay on the CPU",
    )


def device_of(args) -> torch.device | None:
    """The resolved --device of parsed arguments (None when not given). A device this machine
    lacks is a DeviceError (a ValueError: `mcrr` prints it as its one-line error)."""
    text = getattr(args, "device", None)
    return None if text is None else resolve_device(text)
