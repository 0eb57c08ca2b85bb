"""A sweep file and its trials. Pure data: no Ray, no torch.

    name = "M-comparison"
    config = "configs/M-collisions.toml"   # relative to the sweep file, else to the repository
    until = 2_500_000                      # env steps of every trial (equal budgets)
    set = { "train.eval_episodes" = 16 }   # optional: fields set in every trial (not in names)
    [grid]
    variant = ["mcrr", "no_role", "mattar"]
    seed = [0, 1, 2]
    set = { "train.lr" = [5e-4, 1e-3] }    # optional: more fields, each a list of values

Trials are the cartesian product variant x seed x each set field (in the file's order), named
`<variant>-s<seed>[-<field><value>...]`, e.g. `mcrr-s0` or `mcrr-s0-lr0.001`. Each trial's
config is the base config with `--set` overrides (the sweep's fixed `set` fields, then
run.variant, run.seed, run.name and the trial's grid fields), so `mcrr train --config CONFIG --set ...` reproduces it by hand.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..learn.config import VARIANTS, parse_override
from ..toml_io import read_toml

REPO = Path(__file__).resolve().parents[2]
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_TOP_KEYS = {"name", "config", "until", "grid", "set"}
_SWEEP_FIELDS = ("run.variant", "run.seed", "run.name")
_GRID_KEYS = {"variant", "seed", "set"}


@dataclass(frozen=True)
class Trial:
    name: str  # e.g. "mcrr-s0" (a folder name)
    variant: str
    seed: int
    fields: tuple[tuple[str, object], ...] = ()  # (("train.lr", 0.001), ...)
    fixed: tuple[tuple[str, object], ...] = ()  # the sweep's `set` fields, the same in every trial

    def overrides(self, sweep_name: str) -> list[str]:
        """The `--set` texts that make this trial's config from the base config."""
        return (
            [f"{key}={toml_value(value)}" for key, value in self.fixed]
            + [
                f"run.variant={toml_value(self.variant)}",
                f"run.seed={self.seed}",
                f"run.name={toml_value(f'{sweep_name}-{self.name}')}",
            ]
            + [f"{key}={toml_value(value)}" for key, value in self.fields]
        )


@dataclass(frozen=True)
class Sweep:
    path: Path
    name: str
    config: Path  # the base config file
    until: int  # env-step budget of every trial
    trials: list[Trial] = field(default_factory=list)

    def trial_dir(self, out: str | Path, trial: Trial) -> Path:
        return Path(out) / self.name / trial.name


def toml_value(value) -> str:
    """A TOML literal of a sweep value (what `--set` parses back to the same value)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise ValueError(f"unsupported value {value!r}")


def value_label(value) -> str:
    """A value as it appears in a trial name: 0.001, 1e-05, true, a,b for a list."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return ",".join(value_label(v) for v in value)
    return str(value)


def trial_name(variant: str, seed: int, fields=()) -> str:
    return "-".join([variant, f"s{seed}"] + [f"{key.split('.')[-1]}{value_label(v)}" for key, v in fields])


def resolve_config(sweep_path: Path, config: str) -> Path:
    """`config` relative to the sweep file's folder, else to the repository root."""
    for base in (sweep_path.parent, REPO):
        candidate = base / config
        if candidate.exists():
            return candidate.resolve()
    raise ValueError(f"{sweep_path}: config: {config!r} not found beside the sweep file or in {REPO}")


def _list_of(path: Path, key: str, value, kind) -> list:
    if not isinstance(value, list) or not value:
        raise ValueError(f"{path}: {key}: expected a non-empty list, got {value!r}")
    if kind is not None and not all(isinstance(v, kind) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{path}: {key}: expected a list of {kind.__name__}, got {value!r}")
    if len(set(map(repr, value))) != len(value):
        raise ValueError(f"{path}: {key}: a value appears twice in {value!r}")
    return value


def _check_field(path: Path, where: str, key: str, value) -> None:
    if key in _SWEEP_FIELDS:
        raise ValueError(f"{path}: {where}: set by the sweep itself (grid.variant, grid.seed, name)")
    try:
        parse_override(f"{key}={toml_value(value)}")
    except ValueError as e:
        raise ValueError(f"{path}: {where}: {e}") from None


def parse_sweep(raw: dict, path: str | Path = "<sweep>") -> Sweep:
    """A Sweep from the parsed tables of a sweep file; one-line ValueErrors naming the field."""
    path = Path(path)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ValueError(f"{path}: unknown key {sorted(unknown)[0]!r}; expected {', '.join(sorted(_TOP_KEYS))}")
    for key in ("name", "config", "until", "grid"):
        if key not in raw:
            raise ValueError(f"{path}: {key}: missing")
    name = raw["name"]
    if not isinstance(name, str) or not _SAFE_NAME.match(name):
        raise ValueError(f"{path}: name: expected a folder name (letters, digits, _ . + -), got {name!r}")
    if not isinstance(raw["config"], str):
        raise ValueError(f"{path}: config: expected the path of a config file (a string)")
    until = raw["until"]
    if not isinstance(until, int) or isinstance(until, bool) or until < 1:
        raise ValueError(f"{path}: until: expected a number of env steps >= 1, got {until!r}")
    grid = raw["grid"]
    if not isinstance(grid, dict):
        raise ValueError(f"{path}: grid: expected a table")
    unknown = set(grid) - _GRID_KEYS
    if unknown:
        raise ValueError(
            f"{path}: grid.{sorted(unknown)[0]}: unknown; expected variant, seed, set "
            f'(other fields go in grid.set, e.g. set = {{"train.lr" = [1e-3]}})'
        )
    variants = _list_of(path, "grid.variant", grid.get("variant", ["mcrr"]), str)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"{path}: grid.variant: expected one of {', '.join(VARIANTS)}, got {v!r}")
    seeds = _list_of(path, "grid.seed", grid.get("seed", [0]), int)
    sets = grid.get("set", {})
    if not isinstance(sets, dict):
        raise ValueError(f'{path}: grid.set: expected a table of "SECTION.FIELD" = [values]')
    set_axes = []
    for key, values in sets.items():
        values = _list_of(path, f'grid.set."{key}"', values, None)
        for v in values:
            _check_field(path, f'grid.set."{key}"', key, v)
        set_axes.append([(key, v) for v in values])
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise ValueError(f'{path}: set: expected a table of "SECTION.FIELD" = value')
    for key, v in fixed.items():
        _check_field(path, f'set."{key}"', key, v)
        if key in sets:
            raise ValueError(f'{path}: set."{key}": also in grid.set; give it in one of them')
    trials = []
    for variant, seed, *fields in itertools.product(variants, seeds, *set_axes):
        trials.append(Trial(trial_name(variant, seed, fields), variant, seed, tuple(fields), tuple(fixed.items())))
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ValueError(f"{path}: grid: two trials would share the name {dup!r} (fields with the same last part)")
    return Sweep(path=path, name=name, config=resolve_config(path, raw["config"]), until=until, trials=trials)


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    return parse_sweep(read_toml(path, "sweep file"), path)
