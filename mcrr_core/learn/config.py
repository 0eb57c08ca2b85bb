"""Run configuration as data: TOML files under configs/ map onto these dataclasses.

Every field has a default; a config file only names what it changes. A file may start from
another with `extends = "other.toml"` (a path relative to the file): its tables are merged
field by field over the other's, so a variant or a seed is a few lines, not a copy. On the
command line, `--set section.field=VALUE` (VALUE in TOML syntax; bare words are strings)
changes one field more. Unknown sections or fields, and values of the wrong type, are refused
with a one-line error naming the field.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..toml_io import read_toml

if TYPE_CHECKING:
    from ..env.maps import MapSpec

VARIANTS = ("mcrr", "no_role", "mattar", "qmix", "refil", "updet")
TASK_GRADIENTS = ("shared", "own_adam", "balanced")


@dataclass(frozen=True)
class VariantFlags:
    """What each variant keeps (docs/design.md, "Variants"); one code path, these flags choose."""

    role_encoder: bool  # role encoder + contrastive loss + k-means
    role_in_q: bool  # z_i^t is an input of the individual Q-network
    role_in_mixer: bool  # z_i^t indexes the mixer's attention (the paper's "w/o Role" drops it)
    task_rep: bool  # task representations (MATTAR stage)
    agent_net: str = "gru"  # "gru": entity attention + GRU; "transformer": UPDeT's
    imagined_groups: bool = False  # REFIL's randomized entity groups and imagined TD loss

    @staticmethod
    def of(variant: str) -> VariantFlags:
        # refil and updet are the paper's other baselines: no role module, no task
        # representations; they transfer through their population-invariant networks alone.
        table = {
            "mcrr": (True, True, True, True),
            "no_role": (True, True, False, True),
            "mattar": (False, False, False, True),
            "qmix": (False, False, False, False),
            "refil": (False, False, False, False, "gru", True),
            "updet": (False, False, False, False, "transformer"),
        }
        if variant not in table:
            raise ValueError(f"run.variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")
        return VariantFlags(*table[variant])


@dataclass
class RunSection:
    name: str = "run"
    variant: str = "mcrr"  # mcrr | no_role | mattar | qmix | refil | updet
    series: str = "M"  # task series: SZ | M | MMM (or a custom map file's); the
    # tools evaluate and transfer on every task of it
    source_tasks: list[str] = field(default_factory=lambda: ["3m"])
    seed: int = 0
    total_env_steps: int = 300_000  # env steps over all source tasks together
    threads: int = 2  # torch intra-op threads
    init_from: str = ""  # fine-tuning: start from this checkpoint's weights, with the
    # (fitted) task representations it holds for source_tasks


@dataclass
class ModelSection:
    hidden: int = 64  # GRU / embedding width (pymarl/ACORM)
    heads: int = 4  # entity-attention heads of the agent network
    role_dim: int = 32  # z_i^t width (ACORM)
    task_dim: int = 8  # task representation width (>= number of source tasks)
    mixer_embed: int = 32  # mixer token / hypernetwork width
    mixer_heads: int = 1
    transformer_depth: int = 2  # blocks of the updet variant's agent network (UPDeT: 2)

    def validate(self) -> None:
        """Every size at least 1 and every head count a divisor of its width, so that a bad
        config fails here, naming the field, rather than inside a network."""
        for name in ("hidden", "heads", "role_dim", "task_dim", "mixer_embed", "mixer_heads", "transformer_depth"):
            value = getattr(self, name)
            if value < 1:
                raise ValueError(f"model.{name}: expected an integer >= 1, got {value}")
        for heads, width in (("heads", "hidden"), ("mixer_heads", "mixer_embed")):
            if getattr(self, width) % getattr(self, heads):
                raise ValueError(
                    f"model.{heads}: expected a divisor of model.{width} "
                    f"({getattr(self, width)}), got {getattr(self, heads)}"
                )


@dataclass
class TrainSection:
    envs_per_task: int = 16  # simulator copies collecting for each task (continuously;
    # more copies batch the acting: 16 give 1.4x 8 on 3m)
    episodes_per_iteration: int = 8  # episodes collected per task between two updates (pymarl)
    task_repeats: list[int] = field(default_factory=list)
    # multi-task share: each training round runs this many
    # iterations (collect + update) of each source task, in
    # run.source_tasks order; empty = 1 each (equal episodes)
    batch_episodes: int = 32  # episodes per TD update
    length_chunks: int = 4  # a batch's episodes run in up to this many chunks of
    # similar length (less padding; same loss); 1 = one piece
    buffer_episodes: int = 5000  # replay capacity per task
    lr: float = 5e-4  # Adam
    gamma: float = 0.99
    td_lambda: float = 0.0  # TD(lambda) targets; 0 = one-step QMIX (the paper's);
    # pymarl2 uses 0.6 on hard SMAC maps
    time_out_terminal: bool = False  # true: a time-out ends the value (no bootstrap past it); false:
    # a truncation (SMAC/pymarl); see td_loss.py
    grad_clip: float = 10.0
    task_gradients: str = "shared"  # multi-task steps (see learner.py): "shared" one Adam, raw
    # gradients; "own_adam" one Adam state per source task;
    # "balanced" one Adam, each task's gradient rescaled to the
    # tasks' common running norm. Shared, a task whose gradients
    # are small beside the others' takes small steps
    # (tools/task_gradient_scale.py measures it)
    imagined_weight: float = 0.5  # refil: loss = (1 - w) TD + w imagined TD (REFIL's lambda)
    target_update_episodes: int = 200  # target networks copied every this many collected episodes
    # of a task (pymarl's target_update_interval, in episodes):
    # every target_update_episodes / episodes_per_iteration updates
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_anneal_steps: int = 50_000  # per task
    role_interval: int = 10  # T_d: contrastive update (fresh k-means) every T_d TD updates;
    # ACORM uses 200 over runs of millions of steps
    role_updates: int = 1  # contrastive optimiser steps each time
    n_clusters: int = 3  # K
    momentum_tau: float = 0.005  # ACORM's soft update: key = tau*online + (1-tau)*key
    eval_interval_steps: int = 10_000  # env steps (all tasks) between greedy evaluations
    eval_episodes: int = 32
    save_interval_steps: int = 50_000
    keep_best: bool = True  # also write OUT/best/: the weights of the evaluation with the
    # highest mean greedy source win rate (see trainer.py)
    save_buffers: bool = True  # replay buffers in resumable checkpoints (not in shipped ones)
    resume_exact: bool = True  # also the simulators' states and partly collected episodes;
    # false: a resumed run restarts its episodes (small resume/)


@dataclass
class TaskRepSection:
    explore_steps: int = 50_000  # exploratory env steps per source task (random policy)
    explainer_iterations: int = 2_000  # explainer updates (one per source task each)
    explainer_batch: int = 512  # transitions per explainer update
    explainer_lr: float = 1e-3
    transfer_steps: int = 50_000  # env steps of an unseen task used to fit its weights
    transfer_iterations: int = 500
    transfer_lr: float = 0.05
    cache_dir: str = ""  # reuse the stage's result across runs (variants, resumed
    # runs) with the same source tasks, seed and settings


# The map fields a run may set for all of its tasks (and `mcrr play` for one), docs/simulator.md.
RULE_FIELDS = (
    "opponent",
    "opponent_decides",
    "idle_agents_attack",
    "unit_separation",
    "cooldown_jitter",
    "random_unit_order",
)
SWITCH_FIELDS = RULE_FIELDS[2:]  # the true/false rules
# How a config.json without the fields cooldown_jitter and random_unit_order is read: its runs
# played every switch that neither their [env] nor the map file set as off (exact cooldowns,
# simultaneous resolution, no collisions).
LEGACY_ENV = {"unset_switches": "off"}


@dataclass
class EnvSection:
    """Simulator rules for every task of the run: its source tasks, its evaluations, and the
    unseen tasks that `mcrr transfer`, `evaluate` and `replay` run with its checkpoint. An empty
    string (opponent, opponent_decides) or an absent switch keeps each map's own value
    (mcrr_core/maps/*.toml, where SC2's randomness and collisions are on); a value replaces it.
    A checkpoint's config.json is read with read_checkpoint_config (the rules it was trained with)."""

    opponent: str = ""  # "" | attack_move | hold_position | smax_heuristic
    opponent_decides: str = ""  # "" | loop | step
    idle_agents_attack: bool | None = None  # true: idle agents fire at the closest enemy in range
    unit_separation: bool | None = None  # false: ground units overlap (true: they collide, SC2)
    cooldown_jitter: bool | None = None  # false: exact weapon cooldowns (true: -1..+2 loops, SC2)
    random_unit_order: bool | None = None  # false: simultaneous resolution (true: random order, SC2)
    unset_switches: str = "default"  # a switch set neither here nor in the map file: "default" the
    # maps' default (maps.SWITCH_DEFAULTS); "off" off (LEGACY_ENV)

    def apply(self, spec: MapSpec) -> MapSpec:
        """The map with this section's rules in place of its own."""
        changes = {name: getattr(self, name) for name in RULE_FIELDS if getattr(self, name) not in ("", None)}
        if self.unset_switches == "off":
            changes.update(
                {name: False for name in SWITCH_FIELDS if name not in changes and name not in spec.set_fields}
            )
        return replace(spec, **changes) if changes else spec

    def validate(self) -> None:
        from ..env.maps import OPPONENT_CLOCKS, OPPONENTS

        if self.unset_switches not in ("default", "off"):
            raise ValueError(f'env.unset_switches: expected "default" or "off", got {self.unset_switches!r}')
        for name, allowed in (("opponent", OPPONENTS), ("opponent_decides", OPPONENT_CLOCKS)):
            value = getattr(self, name)
            if value and value not in allowed:
                raise ValueError(
                    f'env.{name}: expected one of {", ".join(allowed)} (or "" for each map\'s own), got {value!r}'
                )


@dataclass
class TrainConfig:
    run: RunSection = field(default_factory=RunSection)
    model: ModelSection = field(default_factory=ModelSection)
    train: TrainSection = field(default_factory=TrainSection)
    task_rep: TaskRepSection = field(default_factory=TaskRepSection)
    env: EnvSection = field(default_factory=EnvSection)

    @property
    def flags(self) -> VariantFlags:
        return VariantFlags.of(self.run.variant)

    def task_map(self, task: str) -> MapSpec:
        """The map a task of this run is played on: the named map under the run's [env] rules."""
        from ..env.maps import get_map

        return self.env.apply(get_map(task))

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> TrainConfig:
        VariantFlags.of(self.run.variant)
        self.model.validate()
        self.env.validate()
        if not self.run.source_tasks:
            raise ValueError("run.source_tasks: expected at least one task")
        if self.flags.task_rep and self.model.task_dim < len(self.run.source_tasks):
            raise ValueError(
                f"model.task_dim: must be >= the number of source tasks "
                f"({len(self.run.source_tasks)}) for orthogonal representations"
            )
        from ..env.maps import get_map

        for task in self.run.source_tasks:
            series = get_map(task).series
            if series != self.run.series:
                raise ValueError(
                    f"run.source_tasks: {task} belongs to series {series}, not run.series {self.run.series!r}"
                )
        if self.run.variant == "qmix" and len(self.run.source_tasks) != 1:
            raise ValueError("run.variant: qmix is the single-task reference; give one source task")
        if not 0.0 <= self.train.td_lambda <= 1.0:
            raise ValueError(f"train.td_lambda: expected a number in [0, 1], got {self.train.td_lambda}")
        if not 0.0 <= self.train.imagined_weight <= 1.0:
            raise ValueError(f"train.imagined_weight: expected a number in [0, 1], got {self.train.imagined_weight}")
        if self.train.task_gradients not in TASK_GRADIENTS:
            raise ValueError(
                f"train.task_gradients: expected one of {', '.join(TASK_GRADIENTS)}, got {self.train.task_gradients!r}"
            )
        repeats = self.train.task_repeats
        if repeats and (len(repeats) != len(self.run.source_tasks) or min(repeats) < 1):
            raise ValueError(
                f"train.task_repeats: expected one integer >= 1 per source task "
                f"({len(self.run.source_tasks)}), got {repeats}"
            )
        if self.train.target_update_episodes < self.train.episodes_per_iteration:
            raise ValueError("train.target_update_episodes: must be >= train.episodes_per_iteration")
        return self


# Fields that older checkpoints hold and the config no longer has; read and ignored so those load.
RETIRED_FIELDS = {"run.unseen_tasks"}
# Fields that older checkpoints hold under another name, read as the current field: old name ->
# (field in the same section, {old value: new value}).
RENAMED_FIELDS = {"train.optimizer_per_task": ("task_gradients", {True: "own_adam", False: "shared"})}


def _build(cls, raw: dict, where: str):
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a table")
    known = {f.name: f for f in fields(cls)}
    kwargs = {}
    for key, value in raw.items():
        name = f"{where}.{key}".lstrip(".")
        if name in RETIRED_FIELDS:
            continue
        if name in RENAMED_FIELDS:
            key, values = RENAMED_FIELDS[name]
            match = [new for old, new in values.items() if type(old) is type(value) and old == value]
            if not match:
                raise ValueError(
                    f"{name}: expected one of {', '.join(map(repr, values))} (read as {where}.{key}), got {value!r}"
                )
            value = match[0]
        if key not in known:
            raise ValueError(f"{where}.{key}: unknown field; expected one of {', '.join(known)}")
        f = known[key]
        default = f.default_factory() if f.default_factory is not MISSING else f.default
        if default is None:  # a switch that may be absent: true, false, or the map's own
            if value == "":
                value = None
            if value is not None and not isinstance(value, bool):
                raise ValueError(
                    f'{where}.{key}: expected bool (or "" for each map\'s own value), got {value!r}'.lstrip(".")
                )
            kwargs[key] = value
            continue
        if is_dataclass(default):
            kwargs[key] = _build(type(default), value, f"{where}.{key}" if where else key)
            continue
        expected = type(default)
        ok = isinstance(value, expected) and not (expected is int and isinstance(value, bool))
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if expected is list:
            item = int if f.type == "list[int]" else str
            ok = isinstance(value, list) and all(isinstance(v, item) and not isinstance(v, bool) for v in value)
            expected_name = f"a list of {item.__name__}"
        else:
            expected_name = expected.__name__
        if not ok:
            raise ValueError(f"{where}.{key}: expected {expected_name}, got {value!r}".lstrip("."))
        kwargs[key] = value
    return cls(**kwargs)


def config_from_dict(raw: dict, where: str = "") -> TrainConfig:
    return _build(TrainConfig, raw, where).validate()


def read_checkpoint_config(train_config: dict) -> TrainConfig:
    """A checkpoint's train_config (config.json) with the simulator rules it was trained with.

    A config written before the fields cooldown_jitter and random_unit_order existed played every
    switch that neither its [env] nor the map file turned on as off: exact cooldowns,
    simultaneous resolution, no collisions. Its false switches meant "the map's own value"; it is
    read with unset_switches "off" (LEGACY_ENV), which plays each map as it played then. Newer
    configs are read as they are."""
    raw = dict(train_config)
    env = raw.get("env", {})
    if not isinstance(env, dict) or "cooldown_jitter" in env or "random_unit_order" in env:
        return config_from_dict(raw)
    raw["env"] = {**{k: v for k, v in env.items() if v is not False}, **LEGACY_ENV}
    return config_from_dict(raw)


def merge_tables(base: dict, over: dict) -> dict:
    """`over` on top of `base`, table by table (nested dicts merge; other values replace)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def read_config_tables(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict:
    """The raw tables of a config file with its `extends` chain resolved."""
    path = Path(path)
    if path.resolve() in _chain:
        raise ValueError(f"{path}: extends itself through {' -> '.join(p.name for p in _chain)}")
    raw = read_toml(path, "config file")
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str):
        raise ValueError(f"{path}: extends: expected the path of another config file (a string)")
    base = read_config_tables(path.parent / parent, _chain + (path.resolve(),))
    return merge_tables(base, raw)


def parse_override(text: str) -> dict:
    """'train.lr=1e-3' -> {'train': {'lr': 0.001}}; the value is TOML, a bare word a string."""
    import tomllib

    key, sep, value = text.partition("=")
    parts = key.strip().split(".")
    if not sep or len(parts) != 2 or not all(parts):
        raise ValueError(f"--set {text!r}: expected SECTION.FIELD=VALUE, e.g. run.seed=1")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return {parts[0]: {parts[1]: parsed}}


def load_config(path: str | Path, overrides: list[str] = ()) -> TrainConfig:
    """The config of `path` (extends resolved), with `--set` overrides applied in order."""
    path = Path(path)
    raw = read_config_tables(path)
    for text in overrides:
        raw = merge_tables(raw, parse_override(text))
    try:
        return config_from_dict(raw)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
