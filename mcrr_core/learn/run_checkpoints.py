"""What a training run saves and how a resume reads it back.

    OUT/model/   the model alone (config, weights, task representations, metrics, provenance);
                 what `evaluate`, `transfer` and `replay` read
    OUT/best/    the same for the best evaluation so far (train.keep_best)
    OUT/resume/  the full state: weights, target network, optimisers, replay buffers,
                 simulators and partial episodes (train.resume_exact), counters and RNGs

Every field a resume reads is checked first: a missing or malformed one is a one-line
CheckpointError naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .. import checkpoint as ckpt
from .config import read_checkpoint_config

if TYPE_CHECKING:
    from .trainer import Trainer

TRAIN_STATE = ckpt.TRAIN_STATE
# train_state.json fields a resume needs, with the type each must have
TRAIN_STATE_FIELDS: dict[str, type | tuple[type, ...]] = {
    "env_steps": int,
    "iterations": int,
    "evaluations": int,
    "next_eval": int,
    "next_save": int,
    "updates": int,
    "wall_time": (int, float),
    "cpu_time": (int, float),
    "last_eval": dict,
    "task_env_steps": list,
    "recent_wins": list,
    "buffers_saved": bool,
    "rng": dict,
}


def task_reps_record(trainer: Trainer) -> dict:
    if trainer.task_reps is None:
        return {}
    return {
        name: {"z": trainer.task_reps[k].tolist(), "weights": None, "kind": "source"}
        for k, name in enumerate(trainer.cfg.run.source_tasks)
    }


def config_record(trainer: Trainer) -> dict:
    return {
        "format": "mcrr-run-config",
        "train_config": trainer.cfg.to_dict(),
        "series": trainer.series,
        "source_tasks": list(trainer.cfg.run.source_tasks),
    }


def provenance(trainer: Trainer, **extra) -> dict:
    return ckpt.make_provenance(
        seeds={"run": trainer.cfg.run.seed},
        steps={
            "env_steps": trainer.env_steps,
            "iterations": trainer.iterations,
            "updates": trainer.learner.updates,
            **{f"env_steps/{s.name}": s.env_steps for s in trainer.tasks},
        },
        wall_time_s=trainer.wall_time,
        cpu_time_s=trainer.cpu_time,
        evaluation=trainer.last_eval,
        command=trainer.command,
        history=trainer.process_history(),
        **extra,
    )


def model_weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    w = {f"model.{k}": v for k, v in trainer.model.state_dict().items()}
    if trainer.forward_model is not None:
        w.update({f"explainer.{k}": v for k, v in trainer.forward_model.state_dict().items()})
    return w


def generators(trainer: Trainer) -> dict[str, np.random.Generator]:
    """Every numpy generator of the run, by the name it is saved under."""
    out = {"trainer": trainer.rng}
    for s in trainer.tasks:
        out[f"env{s.index}"] = s.env.rng
        out[f"collector{s.index}"] = s.collector.rng
    return out


def td_optimizer_names(trainer: Trainer) -> list[str]:
    """Names of the TD optimisers' states in resume/: "td", or "td.<task>" per source task."""
    if len(trainer.learner.optimizers) == 1:
        return ["td"]
    return [f"td.{name}" for name in trainer.cfg.run.source_tasks]


def save_model(trainer: Trainer, path: Path) -> Path:
    """The model alone (model/ or best/), with a copy of the metric log."""
    extra = {}
    if trainer.best["env_steps"] is not None:
        extra["best"] = {
            "rule": "highest mean greedy win rate over the source tasks",
            **trainer.best,
            "directory": "best",
        }
    metrics = trainer.run_folder.metrics
    return ckpt.save_checkpoint(
        path,
        config=config_record(trainer),
        weights=model_weights(trainer),
        task_reps=task_reps_record(trainer),
        provenance=provenance(trainer, **extra),
        metrics_jsonl=metrics if metrics.exists() else None,
    )


def save_resume(trainer: Trainer, path: Path) -> Path:
    """Everything a resume needs to continue the run exactly."""
    weights = model_weights(trainer)
    weights.update({f"target.{k}": v for k, v in trainer.learner.target.state_dict().items()})
    optim = {name: opt.state_dict() for name, opt in zip(td_optimizer_names(trainer), trainer.learner.optimizers)}
    if trainer.learner.role_optimizer is not None:
        optim["role"] = trainer.learner.role_optimizer.state_dict()
    tc = trainer.cfg.train
    extra = {f"task{s.index}_state": s.state_tensors() for s in trainer.tasks} if tc.resume_exact else {}
    if tc.save_buffers:
        extra.update({f"task{s.index}_buffer": s.buffer.state_tensors() for s in trainer.tasks})
    train_state = {
        "env_steps": trainer.env_steps,
        "episodes": trainer.episodes,
        "iterations": trainer.iterations,
        "evaluations": trainer.evaluations,
        "next_eval": trainer.next_eval,
        "next_save": trainer.next_save,
        "updates": trainer.learner.updates,
        "wall_time": trainer.wall_time,
        "cpu_time": trainer.cpu_time,
        "last_eval": trainer.last_eval,
        "task_env_steps": [s.env_steps for s in trainer.tasks],
        "recent_wins": [list(s.recent_wins) for s in trainer.tasks],
        "buffers_saved": tc.save_buffers,
        "best": trainer.best,
        "gradient_balance": trainer.learner.balance_state(),
        "history": trainer.process_history(),
        "rng": ckpt.capture_rng_state(generators(trainer)),
    }
    return ckpt.save_checkpoint(
        path,
        config=config_record(trainer),
        weights=weights,
        task_reps=task_reps_record(trainer),
        train_state=train_state,
        optimizer_state=optim,
        provenance=provenance(trainer),
        extra_tensors=extra,
    )


# ---------------------------------------------------------------------------------- resume
def _fail(path: Path, name: str, field: str, expected: str) -> ckpt.CheckpointError:
    return ckpt.CheckpointError(f"{path / name}: {field}: {expected}")


def read_resume_config(c: ckpt.Checkpoint):
    """The TrainConfig a resume state was saved with (config.json train_config)."""
    if not isinstance(c.config.get("train_config"), dict):
        raise _fail(c.path, ckpt.CONFIG, "train_config", "missing; expected the run's config (a table)")
    try:
        return read_checkpoint_config(c.config["train_config"])
    except ValueError as e:
        raise ckpt.CheckpointError(f"{c.path / ckpt.CONFIG}: train_config.{e}") from None


def check_train_state(c: ckpt.Checkpoint, n_tasks: int) -> dict[str, Any]:
    """train_state.json with every field a resume reads present and of the right type."""
    ts = c.train_state
    if ts is None:
        raise ckpt.CheckpointError(f"{c.path}: {TRAIN_STATE} missing; not a resumable checkpoint")
    for key, kind in TRAIN_STATE_FIELDS.items():
        if key not in ts:
            raise _fail(c.path, TRAIN_STATE, key, "missing")
        value = ts[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            names = "/".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
            raise _fail(c.path, TRAIN_STATE, key, f"expected {names}, got {type(value).__name__}")
    for key in ("task_env_steps", "recent_wins"):
        if len(ts[key]) != n_tasks:
            raise _fail(c.path, TRAIN_STATE, key, f"expected one entry per source task ({n_tasks}), got {len(ts[key])}")
    if not all(isinstance(v, int) and v >= 0 for v in ts["task_env_steps"]):
        raise _fail(c.path, TRAIN_STATE, "task_env_steps", "expected non-negative integers")
    if not all(isinstance(v, list) for v in ts["recent_wins"]):
        raise _fail(c.path, TRAIN_STATE, "recent_wins", "expected one list of win rates per source task")
    return ts


def _group(c: ckpt.Checkpoint, name: str) -> dict[str, torch.Tensor]:
    if name not in c.extra_tensors:
        raise ckpt.CheckpointError(f"{c.path}: {name}.safetensors missing (train_state.json says it was saved)")
    return c.extra_tensors[name]


def restore_resume(trainer: Trainer, c: ckpt.Checkpoint, ts: dict[str, Any]) -> None:
    """Put a Trainer built from the resume state's config into the saved state."""
    path, cfg = c.path, trainer.cfg
    _load_weights(c, "model", trainer.model)
    _load_weights(c, "target", trainer.learner.target)
    if c.task_reps:
        from .transfer import make_explainer

        missing = [t for t in cfg.run.source_tasks if t not in c.task_reps]
        if missing:
            raise _fail(path, ckpt.TASK_REPS, missing[0], "missing; expected every source task")
        wrong = [t for t in cfg.run.source_tasks if len(c.task_reps[t]["z"]) != cfg.model.task_dim]
        if wrong:
            raise _fail(
                path, ckpt.TASK_REPS, f"{wrong[0]}.z", f"expected {cfg.model.task_dim} numbers (model.task_dim)"
            )
        trainer.task_reps = torch.tensor([c.task_reps[t]["z"] for t in cfg.run.source_tasks])
        trainer.forward_model = make_explainer(cfg).to(trainer.device)
        _load_weights(c, "explainer", trainer.forward_model)
    optimizer_state = c.optimizer_state or {}
    for name, opt in zip(td_optimizer_names(trainer), trainer.learner.optimizers):
        if name not in optimizer_state:
            raise ckpt.CheckpointError(
                f"{path}: optimizer state {name!r} missing (expected {', '.join(td_optimizer_names(trainer))})"
            )
        _load_optimizer(path, name, opt, optimizer_state[name])
    if trainer.learner.role_optimizer is not None:
        if "role" not in optimizer_state:
            raise ckpt.CheckpointError(f"{path}: optimizer state 'role' missing")
        _load_optimizer(path, "role", trainer.learner.role_optimizer, optimizer_state["role"])
    for s in trainer.tasks:
        try:
            if f"task{s.index}_state" in c.extra_tensors:
                s.load_state_tensors(c.extra_tensors[f"task{s.index}_state"])
            if ts["buffers_saved"]:
                s.buffer.load_state_tensors(_group(c, f"task{s.index}_buffer"))
        except (KeyError, ValueError, RuntimeError, TypeError) as e:
            if isinstance(e, ckpt.CheckpointError):
                raise
            raise ckpt.CheckpointError(
                f"{path}: task{s.index} ({s.name}) simulator or buffer state "
                f"does not match the config ({ckpt._short(e)})"
            ) from None
        s.env_steps = ts["task_env_steps"][s.index]
        s.recent_wins.extend(ts["recent_wins"][s.index])
    for key in (
        "env_steps",
        "iterations",
        "evaluations",
        "next_eval",
        "next_save",
        "wall_time",
        "cpu_time",
        "last_eval",
    ):
        setattr(trainer, key, ts[key])
    trainer.episodes = ts.get("episodes", 0)  # not recorded by the first checkpoints
    trainer.best = ts.get("best") or trainer.best  # runs saved before best/ existed start afresh
    trainer.learner.updates = ts["updates"]
    if "gradient_balance" in ts:  # absent from the resume states of runs without "balanced" gradients
        trainer.learner.load_balance_state(ts["gradient_balance"])
    # resume states without a history know only their last process
    trainer.history = ts.get("history") or [
        {
            "command": c.provenance.get("command"),
            "git_commit": c.provenance.get("git_commit"),
            "git_dirty": c.provenance.get("git_dirty"),
            "to_env_steps": ts["env_steps"],
            "note": "earlier processes of this run were not recorded",
        }
    ]
    trainer.segment["from_env_steps"] = trainer.env_steps
    try:
        ckpt.restore_rng_state(ts["rng"], generators(trainer))
    except ckpt.CheckpointError as e:
        raise ckpt.CheckpointError(f"{path / TRAIN_STATE}: rng: {str(e).removeprefix(TRAIN_STATE + ': ')}") from None


def _load_weights(c: ckpt.Checkpoint, prefix: str, module: torch.nn.Module) -> None:
    try:
        ckpt.load_weights_into(module, ckpt.weights_under(c.weights, prefix))
    except ckpt.CheckpointError as e:
        detail = str(e).removeprefix(f"{ckpt.WEIGHTS} ")
        raise ckpt.CheckpointError(f"{c.path / ckpt.WEIGHTS}: the {prefix}.* tensors {detail}") from None


def _load_optimizer(path: Path, name: str, opt: torch.optim.Optimizer, state: Any) -> None:
    try:
        opt.load_state_dict(state)
    except (KeyError, ValueError, TypeError, RuntimeError) as e:
        raise ckpt.CheckpointError(
            f"{path / ckpt.OPTIMIZER_META}: optimizer {name!r} does not match the model ({ckpt._short(e)})"
        ) from None
