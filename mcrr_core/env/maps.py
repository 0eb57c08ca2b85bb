"""Maps as data: each task is a small TOML table (units per side, step limit, difficulty).

The shipped series live in mcrr_core/maps/*.toml. A user adds maps without touching code: put a
TOML file with the same shape in a folder named by the environment variable MCRR_MAP_PATH
(colon-separated folders or files), or pass the file's path wherever a map name is expected
(`--map path/to/my_maps.toml:my_map`, or a path to a file holding exactly one map).

    series = "custom"                  # optional, default "custom"
    replaces_builtin = []              # optional: built-in map names this file redefines (a file
                                       # on MCRR_MAP_PATH may not take one otherwise)
    [maps.4m_vs_2z]
    allies = { marine = 4 }            # unit type -> count, in spawn order
    enemies = { zealot = 2 }
    limit = 80                         # episode step limit
    difficulty = "Hard"                # optional, free text
    paper_role = "unseen"              # optional: "source" | "unseen"
    opponent = "attack_move"           # optional: "attack_move" (SMAC built-in AI) | "hold_position"
                                       # | "smax_heuristic" (chases with move orders, as SMAX's enemy)
    opponent_decides = "loop"          # optional: "loop" (every game loop, as SC2's AI) | "step"
                                       # (once per env step, on the agents' clock, as SMAX's)
    idle_agents_attack = false         # optional: true lets idle agents (stopped, or whose attack
                                       # target died during the step) fire at the closest enemy
                                       # in weapon range, as SC2's idle units auto-acquire
    unit_separation = true             # optional: false lets ground units overlap (true, the
                                       # default, pushes them apart as SC2's units collide)
    cooldown_jitter = true             # optional: false makes every weapon cooldown exact (true,
                                       # the default: each varies by -1..+2 game loops, as SC2's)
    random_unit_order = true           # optional: false resolves every game loop simultaneously
                                       # (true, the default: units act in a random order each
                                       # loop, as SC2's, and a unit killed earlier does not fire)
The last three are SC2's behaviour and on by default; docs/simulator.md describes each rule.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

from ..toml_io import read_toml
from .layout import UNIT_TYPES

PACKAGE_MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"
SERIES_ORDER = ("SZ", "M", "MMM")
MAP_FIELDS = {
    "allies",
    "enemies",
    "limit",
    "difficulty",
    "paper_role",
    "width",
    "height",
    "series",
    "opponent",
    "opponent_decides",
    *("idle_agents_attack", "unit_separation", "cooldown_jitter", "random_unit_order"),
}
# The map's true/false rules and their defaults (SC2's behaviour on, docs/simulator.md)
SWITCH_DEFAULTS = {
    "idle_agents_attack": False,
    "unit_separation": True,
    "cooldown_jitter": True,
    "random_unit_order": True,
}
OPPONENTS = ("attack_move", "hold_position", "smax_heuristic")  # scripted enemy policies, kernels.py
OPPONENT_CLOCKS = ("loop", "step")  # how often the scripted enemy chooses its orders


class MapError(ValueError):
    """A map name or map file that cannot be used; the message is one line."""


@dataclass(frozen=True)
class MapSpec:
    name: str
    series: str
    allies: tuple[tuple[str, int], ...]  # (unit type, count) in spawn order
    enemies: tuple[tuple[str, int], ...]
    limit: int
    difficulty: str = ""
    paper_role: str | None = None  # "source" | "unseen" | None
    width: float = 32.0
    height: float = 32.0
    opponent: str = "attack_move"  # the scripted enemy policy is part of the task
    opponent_decides: str = "loop"  # "loop": every game loop (SC2) | "step": every env step
    idle_agents_attack: bool = False  # idle agents fire at enemies in range (SC2's auto-acquire)
    unit_separation: bool = True  # overlapping ground units push apart (SC2's collision)
    cooldown_jitter: bool = True  # each weapon cooldown varies by -1..+2 game loops (SC2)
    random_unit_order: bool = True  # units act in a random order every game loop (SC2)
    source_file: str = ""
    set_fields: tuple[str, ...] = dataclasses.field(default=(), compare=False)  # the switches the map file sets

    @property
    def ally_units(self) -> list[str]:
        return [t for t, n in self.allies for _ in range(n)]

    @property
    def enemy_units(self) -> list[str]:
        return [t for t, n in self.enemies for _ in range(n)]

    @property
    def n_agents(self) -> int:
        return sum(n for _, n in self.allies)

    @property
    def n_enemies(self) -> int:
        return sum(n for _, n in self.enemies)

    @property
    def agents_have_healer(self) -> bool:
        return "medivac" in self.ally_units

    @property
    def n_target_slots(self) -> int:
        # SMAC: on maps with medivacs the targeted slots are max(n_enemies, n_agents)
        return max(self.n_enemies, self.n_agents) if self.agents_have_healer else self.n_enemies

    @property
    def n_actions(self) -> int:
        return 6 + self.n_target_slots

    def game(self) -> MapSpec:
        """What is played, without what names it: two maps with equal games give the same episodes
        under the same seeds (their names, files and paper roles may differ)."""
        return replace(self, name="", source_file="", paper_role=None)

    def describe_rules(self) -> str:
        """The rules this map plays away from the defaults (SMAC's AI, SC2's randomness and
        collisions), e.g. "unit separation off, cooldown jitter off", or "-"."""
        changed = []
        if self.opponent != OPPONENTS[0]:
            changed.append(f"opponent {self.opponent}")
        if self.opponent_decides != OPPONENT_CLOCKS[0]:
            changed.append(f"opponent decides every {self.opponent_decides}")
        for name, default in SWITCH_DEFAULTS.items():
            if getattr(self, name) != default:
                changed.append(f"{name.replace('_', ' ')} {'on' if getattr(self, name) else 'off'}")
        return ", ".join(changed) or "-"

    def describe_side(self, side: str) -> str:
        groups = self.allies if side == "allies" else self.enemies
        return ", ".join(f"{n} {t}{'s' if n > 1 else ''}" for t, n in groups)


def _parse_side(raw, where: str) -> tuple[tuple[str, int], ...]:
    if not isinstance(raw, dict) or not raw:
        raise MapError(f"{where}: expected a table of unit type -> count, e.g. {{ marine = 3 }}")
    side = []
    for unit, count in raw.items():
        if unit not in UNIT_TYPES:
            raise MapError(f"{where}.{unit}: unknown unit type; expected one of {', '.join(UNIT_TYPES)}")
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise MapError(f"{where}.{unit}: expected a non-negative integer count, got {count!r}")
        if count:
            side.append((unit, count))
    if not side:
        raise MapError(f"{where}: a side needs at least one unit")
    return tuple(side)


def _choice(table: dict, field: str, allowed: tuple[str, ...], where: str) -> str:
    """table[field] (default: the first allowed value), which must be one of allowed."""
    value = table.get(field, allowed[0])
    if value not in allowed:
        raise MapError(f"{where}.{field}: expected one of {', '.join(allowed)}, got {value!r}")
    return value


def parse_map_table(name: str, table, series: str, source: str) -> MapSpec:
    where = f"{source}: maps.{name}"
    if not isinstance(table, dict):
        raise MapError(f"{where}: expected a table with allies, enemies and limit")
    unknown = sorted(set(table) - MAP_FIELDS)
    if unknown:
        raise MapError(f"{where}.{unknown[0]}: unknown field; expected one of {', '.join(sorted(MAP_FIELDS))}")
    for field in ("allies", "enemies", "limit"):
        if field not in table:
            raise MapError(f"{where}.{field}: missing required field")
    limit = table["limit"]
    if not isinstance(limit, int) or isinstance(limit, bool) or limit <= 0:
        raise MapError(f"{where}.limit: expected a positive integer number of steps, got {limit!r}")
    role = table.get("paper_role")
    if role not in (None, "source", "unseen"):
        raise MapError(f'{where}.paper_role: expected "source" or "unseen", got {role!r}')
    opponent = _choice(table, "opponent", OPPONENTS, where)
    opponent_decides = _choice(table, "opponent_decides", OPPONENT_CLOCKS, where)
    switches = {}
    for field, default in SWITCH_DEFAULTS.items():
        value = table.get(field, default)
        if not isinstance(value, bool):
            raise MapError(f"{where}.{field}: expected true or false, got {value!r}")
        switches[field] = value
    size = {}
    for field in ("width", "height"):
        value = table.get(field, 32.0)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not 16 <= value <= 256:
            raise MapError(f"{where}.{field}: expected a number between 16 and 256, got {value!r}")
        size[field] = float(value)
    spec = MapSpec(
        name=name,
        series=str(table.get("series", series)),
        allies=_parse_side(table["allies"], f"{where}.allies"),
        enemies=_parse_side(table["enemies"], f"{where}.enemies"),
        limit=limit,
        difficulty=str(table.get("difficulty", "")),
        paper_role=role,
        opponent=opponent,
        opponent_decides=opponent_decides,
        source_file=source,
        **switches,
        **size,
        set_fields=tuple(name for name in SWITCH_DEFAULTS if name in table),
    )
    if spec.n_agents + spec.n_enemies > 64:
        raise MapError(f"{where}: at most 64 units per map, got {spec.n_agents + spec.n_enemies}")
    return spec


def load_map_file(path: str | Path) -> dict[str, MapSpec]:
    return _read_map_file(path)[0]


def _read_map_file(path: str | Path) -> tuple[dict[str, MapSpec], list[str]]:
    """The maps of a file and its `replaces_builtin` list (built-in map names it may redefine)."""
    path = Path(path)
    raw = read_toml(path, "map file", MapError)
    maps = raw.get("maps")
    if not isinstance(maps, dict) or not maps:
        raise MapError(f"{path}: maps: expected at least one [maps.NAME] table")
    series = raw.get("series", "custom")
    if not isinstance(series, str):
        raise MapError(f"{path}: series: expected a string, got {series!r}")
    replaces = raw.get("replaces_builtin", [])
    if not isinstance(replaces, list) or not all(isinstance(n, str) for n in replaces):
        raise MapError(f"{path}: replaces_builtin: expected a list of built-in map names, got {replaces!r}")
    undefined = [n for n in replaces if n not in maps]
    if undefined:
        raise MapError(f"{path}: replaces_builtin: {undefined[0]!r} is not a map of this file")
    return {name: parse_map_table(name, table, series, str(path)) for name, table in maps.items()}, replaces


def _user_map_files() -> list[Path]:
    files = []
    for entry in filter(None, os.environ.get("MCRR_MAP_PATH", "").split(os.pathsep)):
        p = Path(entry)
        files.extend(sorted(p.glob("*.toml")) if p.is_dir() else [p])
    return files


@cache
def _registry(user_path_key: str) -> dict[str, MapSpec]:
    registry: dict[str, MapSpec] = {}
    for path in sorted(PACKAGE_MAPS_DIR.glob("*.toml")):
        registry.update(load_map_file(path))
    builtin = set(registry)
    for path in _user_map_files():
        maps, replaces = _read_map_file(path)
        taken = sorted(set(maps) & builtin - set(replaces))
        if taken:
            raise MapError(
                f"{path}: maps.{taken[0]}: a built-in map has this name; rename it, or list it "
                f"in replaces_builtin = [...] to redefine the built-in map"
            )
        registry.update(maps)
    return registry


def all_maps() -> dict[str, MapSpec]:
    return _registry(os.environ.get("MCRR_MAP_PATH", ""))


def split_file_map(name: str) -> tuple[str, str]:
    """`file.toml:MAP` -> (file.toml, MAP); any other name -> ("", name)."""
    file_part, colon, map_part = name.partition(":")
    if colon and ":" not in map_part and file_part.endswith(".toml"):
        return file_part, map_part
    return "", name


def short_task_name(name: str) -> str:
    """What progress lines show for a task: `file.toml:5m_sep` -> `5m_sep`; a paper map's name as it is."""
    return split_file_map(name)[1]


def get_map(name: str | MapSpec) -> MapSpec:
    """A map by name, by `file.toml:name`, or by the path of a file holding one map."""
    if isinstance(name, MapSpec):
        return name
    registry = all_maps()
    if name in registry:
        return registry[name]
    file_part, map_part = split_file_map(name)
    if file_part:
        maps = load_map_file(file_part)
        if map_part not in maps:
            raise MapError(f"{file_part}: no map named {map_part!r}; it has {', '.join(maps)}")
        return maps[map_part]
    if name.endswith(".toml"):
        maps = load_map_file(name)
        if len(maps) != 1:
            raise MapError(f"{name}: holds {len(maps)} maps; name one as {name}:MAP")
        return next(iter(maps.values()))
    close = sorted(m for m in registry if m.lower().startswith(name.lower()[:2]))[:6]
    hint = f" (similar: {', '.join(close)})" if close else ""
    raise MapError(f"unknown map {name!r}{hint}; `mcrr maps` lists them, or give a .toml map file")


def maps_of_series(series: str) -> list[MapSpec]:
    series_maps = [m for m in all_maps().values() if m.series == series]
    if not series_maps:
        known = sorted({m.series for m in all_maps().values()})
        raise MapError(f"unknown series {series!r}; expected one of {', '.join(known)}")
    return series_maps
