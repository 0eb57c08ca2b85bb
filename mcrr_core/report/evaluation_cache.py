"""Stored evaluations of `mcrr report`, so that a report re-reads what it already measured.

An entry is reused only for the same evaluation: the key is a hash of everything the result
depends on, namely the checkpoint's weights (their sha256), the task's representation z (a
task refitted by `mcrr transfer` is a new evaluation), the resolved map definition (a user
map file may define a map differently), the run's simulator rules ([env]), the episodes and
seeds, and the code version. The file is JSON: {key: {"win_rate", "win_rate_std", "return"}}.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

from .. import __version__
from ..atomic_io import write_json_atomic

KEY_VERSION = 2  # the layout of the key's fields (evaluation_key)


def evaluation_key(loaded, task: str, episodes: int, seeds) -> str:
    """'<task>:<sha256 of the evaluation's inputs>' (see the module docstring)."""
    weights = loaded.checkpoint.manifest.get("files", {}).get("weights.safetensors", {}).get("sha256", "")
    z = loaded.task_rep(task)
    inputs = {
        "key_version": KEY_VERSION,
        "code_version": __version__,
        "weights_sha256": weights,
        "task": task,
        "z": None if z is None else [float(x) for x in z.tolist()],
        "map": asdict(loaded.cfg.task_map(task).game()),
        "env": asdict(loaded.cfg.env),
        "episodes": episodes,
        "seeds": [int(s) for s in seeds],
    }
    digest = hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()
    return f"{task}:{digest}"


class EvaluationCache:
    """The cache file at ``path`` (None: in memory only); each put is written at once."""

    def __init__(self, path: str | Path | None):
        self.path = Path(path) if path else None
        self.entries: dict = {}
        if self.path and self.path.exists():
            try:
                self.entries = json.loads(self.path.read_text())
            except ValueError as e:
                raise ValueError(f"{self.path}: not a JSON evaluation cache ({e})") from None
            if not isinstance(self.entries, dict):
                raise ValueError(f"{self.path}: expected a JSON object of stored evaluations")

    def __contains__(self, key: str) -> bool:
        return key in self.entries

    def __getitem__(self, key: str) -> dict:
        return self.entries[key]

    def put(self, key: str, result: dict) -> None:
        self.entries[key] = result
        if self.path:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.path, self.entries)
