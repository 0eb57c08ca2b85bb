"""Open a trained checkpoint: rebuild the networks from its config, pick a task's representation."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from .. import checkpoint as ckpt
from ..env.maps import MapError, get_map, maps_of_series
from ..nets.forward_model import EntityForwardModel
from .config import TrainConfig, read_checkpoint_config
from .model import MCRRModel
from .transfer import make_explainer


@dataclass
class LoadedModel:
    path: Path
    checkpoint: ckpt.Checkpoint
    cfg: TrainConfig
    model: MCRRModel
    series: str
    forward_model: EntityForwardModel | None

    @property
    def name(self) -> str:
        if self.path.name == "best":  # a run's best/ weights, beside its model/
            return f"{self.path.parent.name}/best"
        return self.path.parent.name if self.path.name in ("model", "resume") else self.path.name

    @property
    def source_tasks(self) -> list[str]:
        return list(self.cfg.run.source_tasks)

    @property
    def series_tasks(self) -> list[str]:
        return [m.name for m in maps_of_series(self.series)] if self.series != "custom" else self.source_tasks

    def check_task(self, task: str) -> None:
        spec = get_map(task)
        if spec.name not in self.source_tasks and spec.series != self.series:
            raise MapError(
                f"task {task!r} (series {spec.series}) is outside checkpoint {self.path}'s "
                f"series {self.series}; its tasks: {', '.join(self.series_tasks)}"
            )

    def task_kind(self, task: str) -> str:
        return "source" if task in self.source_tasks else "unseen"

    def has_task_rep(self, task: str) -> bool:
        return not self.cfg.flags.task_rep or task in self.checkpoint.task_reps

    def task_rep(self, task: str) -> torch.Tensor | None:
        """z_task for a source or fitted unseen task; None for variants without task representations."""
        self.check_task(task)
        if not self.cfg.flags.task_rep:
            return None
        entry = self.checkpoint.task_reps.get(task)
        if entry is None:
            raise ValueError(
                f"{self.path}: no task representation for unseen task {task!r}; "
                f"run `mcrr transfer {self.path} --task {task}` first"
            )
        return torch.tensor(entry["z"], dtype=torch.float32)


def resolve_checkpoint_dir(path: str | Path) -> Path:
    """A run directory means its model/ checkpoint (or resume/ while training runs)."""
    p = Path(path)
    for sub in ("model", "resume"):
        if (p / sub / "manifest.json").exists() and not (p / "manifest.json").exists():
            return p / sub
    return p


def load_trained(path: str | Path, device: torch.device | None = None) -> LoadedModel:
    """The checkpoint at ``path`` (a run directory means its model/), networks rebuilt. Every
    problem is a one-line CheckpointError naming the file and the field. The weights load on
    the CPU and the networks then move to ``device`` (None: they stay on the CPU)."""
    p = resolve_checkpoint_dir(path)
    c = ckpt.load_checkpoint(p)
    config = p / ckpt.CONFIG
    if c.config.get("format") != "mcrr-run-config" or not isinstance(c.config.get("train_config"), dict):
        raise ckpt.CheckpointError(f"{config}: format: expected 'mcrr-run-config' with a train_config table")
    try:
        cfg = read_checkpoint_config(c.config["train_config"])
    except (ValueError, MapError) as e:
        raise ckpt.CheckpointError(f"{config}: train_config.{e}") from None
    series = c.config.get("series", "custom")
    if not isinstance(series, str):
        raise ckpt.CheckpointError(f"{config}: series: expected a series name (a string), got {series!r}")
    try:
        model = MCRRModel(cfg.model, cfg.flags)
        fm = make_explainer(cfg) if ckpt.weights_under(c.weights, "explainer") else None
    except (ValueError, RuntimeError) as e:
        raise ckpt.CheckpointError(
            f"{config}: train_config.model: networks of these sizes cannot be built ({ckpt._short(e)})"
        ) from None
    for prefix, module in (("model", model), ("explainer", fm)):
        if module is None:
            continue
        try:
            ckpt.load_weights_into(module, ckpt.weights_under(c.weights, prefix))
        except ckpt.CheckpointError as e:
            detail = str(e).removeprefix(f"{ckpt.WEIGHTS} ")
            raise ckpt.CheckpointError(f"{p / ckpt.WEIGHTS}: the {prefix}.* tensors {detail}") from None
    if cfg.flags.task_rep:
        wrong = [t for t, e in c.task_reps.items() if len(e["z"]) != cfg.model.task_dim]
        if wrong:
            raise ckpt.CheckpointError(
                f"{p / ckpt.TASK_REPS}: {wrong[0]}.z: expected {cfg.model.task_dim} "
                f"numbers (model.task_dim), got {len(c.task_reps[wrong[0]]['z'])}"
            )
    model.eval()
    if device is not None:
        model.to(device)
        if fm is not None:
            fm.to(device)
    return LoadedModel(path=p, checkpoint=c, cfg=cfg, model=model, series=series, forward_model=fm)
