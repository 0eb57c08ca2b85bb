"""Transfer: the task-representation stage (Algorithm A1, lines 1-13) and zero-shot transfer
to unseen tasks (the MATTAR stage of MCRR), in one place.

* Source tasks get fixed representations, orthogonal unit vectors
  (``orthogonal_task_representations``, line 1).
* Exploratory data (uniformly random legal actions) from each task fills a ``TransitionSource``;
  random transitions of it train the representation explainer, a forward model, with the source
  tasks' representations held fixed (``train_explainer_step``, lines 5-11;
  ``train_task_representations`` runs the stage, through a cache when configured).
* An unseen task's representation is ``z_new = sum_k w_k z_k`` with ``w = softmax(logits)`` on the
  simplex; with the explainer frozen only the logits are learnt, by minimising the forward-model
  loss on the new task's transitions (``fit_simplex_weights``, ``fit_unseen_task``). ``w`` says
  which source tasks the new one resembles. ``transfer_tasks`` fits tasks of a trained checkpoint
  and stores them in it (``save_fitted_task_reps``).

The explainer is duck-typed in the fitting functions: anything with
``loss(batch, z_task) -> {"total": scalar, ...}`` (``mcrr_core.nets.forward_model.EntityForwardModel``).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from .. import __version__
from .. import checkpoint as ckpt
from ..env.combat_env import CombatEnv
from ..env.maps import MapSpec
from ..nets.forward_model import EntityForwardModel, TransitionBatch, encode_actions
from .collector import EpisodeCollector
from .config import LEGACY_ENV, EnvSection, TrainConfig
from .device import module_device
from .model import own_input

if TYPE_CHECKING:
    from .loading import LoadedModel


def orthogonal_task_representations(n_tasks: int, dim: int, seed: int = 0) -> torch.Tensor:
    """[n_tasks, dim] float32 with orthonormal rows (a random orthonormal frame, seeded)."""
    if n_tasks < 1:
        raise ValueError(f"n_tasks must be >= 1, got {n_tasks}")
    if dim < n_tasks:
        raise ValueError(
            f"cannot make {n_tasks} orthogonal task representations in dimension {dim}: need dim >= n_tasks"
        )
    gen = torch.Generator().manual_seed(seed)
    gauss = torch.randn(dim, n_tasks, generator=gen, dtype=torch.float64)
    q, r = torch.linalg.qr(gauss)  # q [dim, n_tasks], orthonormal columns
    q = q * torch.where(torch.diagonal(r) >= 0, 1.0, -1.0)  # fix column signs: unique frame
    return q.t().contiguous().float()


def simplex_combination(logits: torch.Tensor, source_reps: torch.Tensor):
    """logits [K], source_reps [K, dim] -> (weights [K] = softmax(logits), z [dim] = w @ reps)."""
    weights = torch.softmax(logits, dim=-1)
    return weights, weights @ source_reps


def _batch_stream(batches: Iterable, steps: int):
    """Yield ``steps`` batches: a Sequence is cycled; another iterable is consumed once."""
    if isinstance(batches, Sequence):
        if len(batches) == 0:
            raise ValueError("no batches given")
        for t in range(steps):
            yield batches[t % len(batches)]
    else:
        it = iter(batches)
        for _ in range(steps):
            try:
                yield next(it)
            except StopIteration:
                return


def fit_simplex_weights(
    model: nn.Module,
    source_reps: torch.Tensor,
    batches: Iterable,
    steps: int = 1000,
    lr: float = 0.01,
    seed: int = 0,
):
    """Learn simplex weights over source tasks for a new task with the explainer frozen.

    model: forward model with ``loss(batch, z) -> dict`` (its parameters are not updated; their
      ``requires_grad`` flags and train/eval mode are restored on return);
    source_reps [K, dim]; batches: a list (cycled) or an iterable (consumed, stops early when
      exhausted) of the new task's TransitionBatch; steps Adam steps at learning rate lr;
    seed: seeds the tiny noise (std 1e-3) added to the uniform initial logits.
    Returns (weights [K] on the simplex, z_new [dim], loss history: list[float] per step).
    """
    source_reps = source_reps.detach()
    k = source_reps.shape[0]
    gen = torch.Generator().manual_seed(seed)
    logits = (1e-3 * torch.randn(k, generator=gen)).to(source_reps).requires_grad_(True)
    optimiser = torch.optim.Adam([logits], lr=lr)

    params = list(model.parameters())
    flags = [p.requires_grad for p in params]
    was_training = model.training
    history: list[float] = []
    try:
        for p in params:
            p.requires_grad_(False)
        model.eval()
        for batch in _batch_stream(batches, steps):
            _, z_new = simplex_combination(logits, source_reps)
            loss = model.loss(batch, z_new)["total"]
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            history.append(float(loss.detach()))
    finally:
        for p, flag in zip(params, flags):
            p.requires_grad_(flag)
        model.train(was_training)
    with torch.no_grad():
        weights, z_new = simplex_combination(logits, source_reps)
    return weights.detach(), z_new.detach(), history


def train_explainer_step(
    model: nn.Module,
    optimiser: torch.optim.Optimizer,
    batches_by_task: Mapping[int, object],
    reps: torch.Tensor,
    grad_clip: float | None = 10.0,
) -> dict[str, float]:
    """One iteration of the explainer stage: one optimiser step per source task, in task order.

    batches_by_task: {task index k: TransitionBatch of task k}; reps [K, dim] fixed (detached)
    representations. Returns the losses averaged over the tasks (keys of ``model.loss``) plus
    ``total/task_k`` per task, as floats.
    """
    reps = reps.detach()
    if not batches_by_task:
        raise ValueError("batches_by_task is empty")
    model.train()
    sums: dict[str, float] = {}
    out: dict[str, float] = {}
    for task in sorted(batches_by_task):
        losses = model.loss(batches_by_task[task], reps[task])
        optimiser.zero_grad()
        losses["total"].backward()
        if grad_clip is not None:
            nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimiser.step()
        for name, value in losses.items():
            sums[name] = sums.get(name, 0.0) + float(value.detach())
        out[f"total/task_{task}"] = float(losses["total"].detach())
    n = len(batches_by_task)
    out.update({name: s / n for name, s in sums.items()})
    return out


class TransitionSource:
    """Exploratory transitions of one task, stored compactly (no padding), sampled as TransitionBatch."""

    def __init__(self, task_map: MapSpec, steps: int, seed: int, envs: int = 32):
        env = CombatEnv(task_map, batch_size=envs, seed=seed)
        self.slot_entity = torch.from_numpy(env.slot_entity)
        self.n_entities = env.n_entities
        self._episodes: list[tuple] = []
        collector = EpisodeCollector(env, np.random.default_rng(seed))
        self.env_steps = 0
        while self.env_steps < steps:
            self.env_steps += collector.collect(None, None, 1.0, envs, self)["env_steps"]
        names = list(self._episodes[0][0])
        # obs at t and t+1 of every step, concatenated over episodes
        self.now = {k: np.concatenate([ep[0][k][:-1] for ep in self._episodes]) for k in names}
        self.next = {
            k: np.concatenate([ep[0][k][1:] for ep in self._episodes])
            for k in ("obs_own", "obs_entities", "state_ally", "state_enemy")
        }
        self.actions = np.concatenate([ep[1] for ep in self._episodes])
        self.reward = np.concatenate([ep[2] for ep in self._episodes])
        self.size = len(self.reward)
        del self._episodes

    def add(self, obs, actions, reward, terminated, won, length) -> None:
        """Episode sink for EpisodeCollector: keeps the real steps only (entities in float16)."""
        self._episodes.append(
            (
                {
                    k: (v[: length + 1].astype(np.float16) if k == "obs_entities" else v[: length + 1].copy())
                    for k, v in obs.items()
                },
                actions[:length].copy(),
                reward[:length].copy(),
            )
        )

    def sample(self, n: int, rng: np.random.Generator) -> TransitionBatch:
        idx = rng.integers(self.size, size=n)

        def pick(arrays, name):
            arr = arrays[name][idx]
            return torch.from_numpy(arr.astype(np.float32) if arr.dtype == np.float16 else arr)

        now = {name: pick(self.now, name) for name in self.now}
        actions = torch.from_numpy(self.actions[idx].astype(np.int64))
        action_basic, action_target = encode_actions(actions, self.slot_entity, self.n_entities)
        return TransitionBatch(
            own_in=own_input(now),
            entities=now["obs_entities"],
            entity_mask=now["obs_entity_mask"],
            action_basic=action_basic,
            action_target=action_target,
            state_env=now["state_env"],
            state_ally=now["state_ally"],
            state_enemy=now["state_enemy"],
            ally_alive=now["ally_alive"],
            enemy_alive=now["enemy_alive"],
            next_own=pick(self.next, "obs_own"),
            next_entities=pick(self.next, "obs_entities"),
            next_state_ally=pick(self.next, "state_ally"),
            next_state_enemy=pick(self.next, "state_enemy"),
            reward=torch.from_numpy(self.reward[idx]),
        )


def transition_batch_to(batch: TransitionBatch, device: torch.device) -> TransitionBatch:
    """The batch's tensors on ``device`` (the batch itself where they are there already)."""
    if batch.own_in.device == device:
        return batch
    return replace(
        batch,
        **{f.name: getattr(batch, f.name).to(device) for f in fields(batch) if getattr(batch, f.name) is not None},
    )


def make_explainer(cfg: TrainConfig) -> EntityForwardModel:
    """The representation explainer sized by the run's [model] section."""
    return EntityForwardModel(task_dim=cfg.model.task_dim, hidden=cfg.model.hidden)


def _stage_key(cfg: TrainConfig) -> str:
    fields = {
        "sources": list(cfg.run.source_tasks),
        "seed": cfg.run.seed,
        "task_dim": cfg.model.task_dim,
        "hidden": cfg.model.hidden,
        "task_rep": {k: v for k, v in asdict(cfg.task_rep).items() if k.startswith(("explore", "explainer"))},
        "version": __version__,
    }
    if cfg.env != EnvSection(
        **LEGACY_ENV
    ):  # rules enter the key only where they differ from the rules of configs without [env]
        fields["env"] = asdict(cfg.env)
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def train_task_representations(
    cfg: TrainConfig, log=print, device: torch.device | None = None
) -> tuple[EntityForwardModel, torch.Tensor, dict]:
    """Stage 1, through the cache when task_rep.cache_dir is set. The explainer is trained and
    returned on ``device`` (None: the CPU); the representations [K, task_dim] are on the CPU."""
    device = torch.device("cpu") if device is None else device
    if not cfg.task_rep.cache_dir:
        return _train_task_representations(cfg, log, device)
    path = Path(cfg.task_rep.cache_dir) / _stage_key(cfg)
    if (path / "manifest.json").exists():
        c = ckpt.load_checkpoint(path)
        model = make_explainer(cfg)
        ckpt.load_weights_into(model, c.weights)
        reps = torch.tensor([c.task_reps[t]["z"] for t in cfg.run.source_tasks], dtype=torch.float32)
        log(f"task representations: reusing the stage computed in {path}")
        return model.to(device), reps, dict(c.config["info"], cached=str(path))
    model, reps, info = _train_task_representations(cfg, log, device)
    ckpt.save_checkpoint(
        path,
        config={"format": "mcrr-task-rep-cache", "info": info},
        weights=model.state_dict(),
        task_reps={
            t: {"z": reps[k].tolist(), "weights": None, "kind": "source"} for k, t in enumerate(cfg.run.source_tasks)
        },
        provenance={"seeds": {"run": cfg.run.seed}},
    )
    return model, reps, info


def _train_task_representations(
    cfg: TrainConfig, log=print, device: torch.device | None = None
) -> tuple[EntityForwardModel, torch.Tensor, dict]:
    """Stage 1: orthogonal source representations [K, task_dim] and the trained explainer
    (on ``device``; None: the CPU)."""
    device = torch.device("cpu") if device is None else device
    tr, seed = cfg.task_rep, cfg.run.seed
    tasks = cfg.run.source_tasks
    reps = orthogonal_task_representations(len(tasks), cfg.model.task_dim, seed=seed)
    start = time.perf_counter()
    sources = {}
    for k, task in enumerate(tasks):
        sources[k] = TransitionSource(cfg.task_map(task), tr.explore_steps, seed + 1000 * k)
        log(
            f"task representations: {tr.explore_steps} exploratory steps of {task} collected "
            f"({time.perf_counter() - start:.0f} s)"
        )
    torch.manual_seed(seed)
    model = make_explainer(cfg).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=tr.explainer_lr)
    rng = np.random.default_rng(seed)
    losses = {}
    device_reps = reps.to(device)
    for it in range(tr.explainer_iterations):
        batches = {k: transition_batch_to(src.sample(tr.explainer_batch, rng), device) for k, src in sources.items()}
        losses = train_explainer_step(model, opt, batches, device_reps)
        if (it + 1) % max(1, tr.explainer_iterations // 5) == 0:
            log(
                f"task representations: explainer iteration {it + 1}/{tr.explainer_iterations}, "
                f"forward-model loss {losses['total']:.4f}"
            )
    return model, reps, {"explainer_loss": losses.get("total"), "seconds": time.perf_counter() - start}


def fit_unseen_task(
    model: EntityForwardModel, reps: torch.Tensor, task: str, cfg: TrainConfig, seed: int = 0, log=print
) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    """z_new = sum_i w_i z_i with w on the simplex, explainer frozen (MATTAR transfer)."""
    tr = cfg.task_rep
    log(f"transfer: collecting {tr.transfer_steps} exploratory steps of {task}")
    source = TransitionSource(cfg.task_map(task), tr.transfer_steps, seed + 7)
    rng = np.random.default_rng(seed)
    device = module_device(model)  # the batches and the weights' logits live where the explainer does
    batches = [
        transition_batch_to(source.sample(tr.explainer_batch, rng), device)
        for _ in range(min(tr.transfer_iterations, 200))
    ]
    log(f"transfer: fitting simplex weights for {task} ({tr.transfer_iterations} steps)")
    weights, z_new, history = fit_simplex_weights(
        model, reps.to(device), batches, steps=tr.transfer_iterations, lr=tr.transfer_lr, seed=seed
    )
    return weights.cpu(), z_new.cpu(), history


def transfer_tasks(loaded: LoadedModel, tasks: list[str], seed: int = 0, log=print) -> dict[str, dict]:
    """Fit z_new = sum_i w_i z_i for each unseen task and store it in the checkpoint."""
    if not loaded.cfg.flags.task_rep:
        raise ValueError(f"{loaded.path}: variant {loaded.cfg.run.variant} has no task representations to transfer")
    if loaded.forward_model is None:
        raise ValueError(f"{loaded.path}: checkpoint has no representation explainer weights")
    sources = loaded.source_tasks
    reps = torch.tensor([loaded.checkpoint.task_reps[t]["z"] for t in sources], dtype=torch.float32)
    fitted = {}
    for task in tasks:
        loaded.check_task(task)
        if task in sources:
            raise ValueError(f"{task} is a source task of {loaded.path}; transfer fits unseen tasks")
        if len(sources) == 1:  # the simplex over one source is a point: w = 1, nothing to fit
            log(f"transfer: {task}: one source task ({sources[0]}), so w = 1 without fitting")
            weights, z_new, history = [1.0], reps[0], []
        else:
            weights, z_new, history = fit_unseen_task(loaded.forward_model, reps, task, loaded.cfg, seed=seed, log=log)
        fitted[task] = {
            "z": z_new.tolist(),
            "weights": {s: float(w) for s, w in zip(sources, weights)},
            "kind": "fitted",
            "fit_loss": history[-1] if history else None,
        }
    save_fitted_task_reps(loaded, fitted)
    return fitted


def save_fitted_task_reps(loaded: LoadedModel, fitted: dict[str, dict]) -> None:
    """Store fitted unseen-task representations in the checkpoint (atomic re-save)."""
    c = loaded.checkpoint
    task_reps = dict(c.task_reps)
    task_reps.update(fitted)
    metrics = loaded.path / "metrics.jsonl"  # read into memory before the directory swap
    ckpt.save_checkpoint(
        loaded.path,
        config=c.config,
        weights=c.weights,
        task_reps=task_reps,
        train_state=c.train_state,
        optimizer_state=c.optimizer_state,
        provenance=c.provenance,
        extra_tensors=c.extra_tensors or None,
        metrics_jsonl=metrics if metrics.exists() else None,
    )
    c.task_reps = task_reps
