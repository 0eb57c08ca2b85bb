"""Unit data (from units.toml) and the rules constants of the combat simulator."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .layout import UNIT_TYPES

UNITS_FILE = Path(__file__).with_name("units.toml")


@dataclass(frozen=True)
class Rules:
    """Game rules shared by every map (SMAC defaults; docs/simulator.md)."""

    game_loops_per_second: float = 22.4  # SC2 "faster" speed
    loops_per_step: int = 8  # SMAC step_mul
    sight_range: float = 9.0
    shoot_range: float = 6.0  # SMAC's range for attack-action availability
    move_amount: float = 2.0  # a move order targets a point this far away
    shield_regen_delay: float = 7.1  # seconds without damage before shields regenerate
    shield_regen_rate: float = 2.8  # shield per second
    min_damage: float = 0.5  # armor never lowers a hit that reaches hp below this
    reward_scale_rate: float = 20.0  # SMAC: rewards scaled so a perfect episode sums to 20
    reward_death_value: float = 10.0
    reward_win: float = 200.0

    @property
    def loop_seconds(self) -> float:
        return 1.0 / self.game_loops_per_second


@dataclass(frozen=True)
class UnitType:
    name: str
    type_id: int  # index in the global vocabulary layout.UNIT_TYPES
    hp: float
    shield: float
    armor: float
    attributes: tuple[str, ...]
    damage: float
    bonus_vs_armored: float
    hits: int
    cooldown: float
    range: float
    speed: float
    radius: float
    hits_air: bool
    heal_rate: float = 0.0
    heal_hp_per_energy: float = 1.0
    energy_start: float = 0.0
    energy_max: float = 0.0
    energy_regen: float = 0.0

    @property
    def is_healer(self) -> bool:
        return self.heal_rate > 0

    def has(self, attribute: str) -> bool:
        return attribute in self.attributes


def load_unit_types(path: Path = UNITS_FILE) -> dict[str, UnitType]:
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    unknown = sorted(set(raw) - set(UNIT_TYPES))
    if unknown:
        raise ValueError(f"{path}: unknown unit type(s) {unknown}; the vocabulary is {list(UNIT_TYPES)}")
    units = {}
    for name, fields in raw.items():
        fields = dict(fields)
        fields["attributes"] = tuple(fields.get("attributes", ()))
        units[name] = UnitType(name=name, type_id=UNIT_TYPES.index(name), **fields)
    return units


UNIT_TYPES_DATA = load_unit_types()


@dataclass(frozen=True)
class UnitArrays:
    """Per-unit static parameters of one map, index u = agents 0..N-1 then enemies N..N+M-1."""

    type_id: np.ndarray  # [U] int64
    team: np.ndarray  # [U] int64, 0 = agents, 1 = enemies
    hp_max: np.ndarray  # [U] float64
    shield_max: np.ndarray
    armor: np.ndarray
    armored: np.ndarray  # [U] bool
    bio: np.ndarray  # [U] bool
    air: np.ndarray  # [U] bool
    hits_air: np.ndarray  # [U] bool
    damage: np.ndarray
    bonus_vs_armored: np.ndarray
    hits: np.ndarray  # [U] int64
    cooldown: np.ndarray
    weapon_range: np.ndarray
    speed: np.ndarray
    radius: np.ndarray
    healer: np.ndarray  # [U] bool
    heal_rate: np.ndarray
    heal_hp_per_energy: np.ndarray
    energy_start: np.ndarray
    energy_max: np.ndarray
    energy_regen: np.ndarray


def unit_arrays(names: list[str], team: list[int]) -> UnitArrays:
    types = [UNIT_TYPES_DATA[n] for n in names]

    def col(attr, dtype=np.float64):
        return np.array([getattr(t, attr) for t in types], dtype=dtype)

    return UnitArrays(
        type_id=col("type_id", np.int64),
        team=np.array(team, dtype=np.int64),
        hp_max=col("hp"),
        shield_max=col("shield"),
        armor=col("armor"),
        armored=np.array([t.has("armored") for t in types]),
        bio=np.array([t.has("bio") for t in types]),
        air=np.array([t.has("air") for t in types]),
        hits_air=col("hits_air", bool),
        damage=col("damage"),
        bonus_vs_armored=col("bonus_vs_armored"),
        hits=col("hits", np.int64),
        cooldown=col("cooldown"),
        weapon_range=col("range"),
        speed=col("speed"),
        radius=col("radius"),
        healer=np.array([t.is_healer for t in types]),
        heal_rate=col("heal_rate"),
        heal_hp_per_energy=col("heal_hp_per_energy"),
        energy_start=col("energy_start"),
        energy_max=col("energy_max"),
        energy_regen=col("energy_regen"),
    )
