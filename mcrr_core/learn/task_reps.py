"""The task-representation stage (Algorithm A1, lines 1-13) and transfer to unseen tasks.

Exploratory data (uniformly random legal actions) from each task fills an episode buffer;
random (episode, step) transitions of it train the representation explainer with the source
tasks' fixed orthogonal representations, and later fit an unseen task's simplex weights.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..env.combat_env import CombatEnv
from ..env.maps import MapSpec
from ..nets.forward_model import EntityForwardModel, TransitionBatch, encode_actions
from .collector import EpisodeCollector
from .config import EnvSection, TrainConfig
from .model import own_input
from .task_transfer import fit_simplex_weights, orthogonal_task_representations, train_explainer_step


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
        self.next = {k: np.concatenate([ep[0][k][1:] for ep in self._episodes])
                     for k in ("obs_own", "obs_entities", "state_ally", "state_enemy")}
        self.actions = np.concatenate([ep[1] for ep in self._episodes])
        self.reward = np.concatenate([ep[2] for ep in self._episodes])
        self.size = len(self.reward)
        del self._episodes

    def add(self, obs, actions, reward, terminated, won, length) -> None:
        """Episode sink for EpisodeCollector: keeps the real steps only (entities in float16)."""
        self._episodes.append(({k: (v[: length + 1].astype(np.float16) if k == "obs_entities"
                                    else v[: length + 1].copy()) for k, v in obs.items()},
                               actions[:length].copy(), reward[:length].copy()))

    def sample(self, n: int, rng: np.random.Generator) -> TransitionBatch:
        idx = rng.integers(self.size, size=n)

        def pick(arrays, name):
            arr = arrays[name][idx]
            return torch.from_numpy(arr.astype(np.float32) if arr.dtype == np.float16 else arr)
        now = {name: pick(self.now, name) for name in self.now}
        actions = torch.from_numpy(self.actions[idx].astype(np.int64))
        action_basic, action_target = encode_actions(actions, self.slot_entity, self.n_entities)
        return TransitionBatch(
            own_in=own_input(now), entities=now["obs_entities"], entity_mask=now["obs_entity_mask"],
            action_basic=action_basic, action_target=action_target, state_env=now["state_env"],
            state_ally=now["state_ally"], state_enemy=now["state_enemy"], ally_alive=now["ally_alive"],
            enemy_alive=now["enemy_alive"], next_own=pick(self.next, "obs_own"),
            next_entities=pick(self.next, "obs_entities"), next_state_ally=pick(self.next, "state_ally"),
            next_state_enemy=pick(self.next, "state_enemy"),
            reward=torch.from_numpy(self.reward[idx]))


def make_explainer(cfg: TrainConfig) -> EntityForwardModel:
    """The representation explainer sized by the run's [model] section."""
    return EntityForwardModel(task_dim=cfg.model.task_dim, hidden=cfg.model.hidden)


def _stage_key(cfg: TrainConfig) -> str:
    fields = {"sources": list(cfg.run.source_tasks), "seed": cfg.run.seed, "task_dim": cfg.model.task_dim,
              "hidden": cfg.model.hidden, "task_rep": {k: v for k, v in asdict(cfg.task_rep).items()
                                                       if k.startswith(("explore", "explainer"))},
              "version": __version__}
    if cfg.env != EnvSection():                 # runs without [env] rules keep their earlier keys
        fields["env"] = asdict(cfg.env)
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def train_task_representations(cfg: TrainConfig, log=print) -> tuple[EntityForwardModel, torch.Tensor, dict]:
    """Stage 1, through the cache when task_rep.cache_dir is set."""
    if not cfg.task_rep.cache_dir:
        return _train_task_representations(cfg, log)
    from .. import checkpoint as ckpt
    path = Path(cfg.task_rep.cache_dir) / _stage_key(cfg)
    if (path / "manifest.json").exists():
        c = ckpt.load_checkpoint(path)
        model = make_explainer(cfg)
        ckpt.load_weights_into(model, c.weights)
        reps = torch.tensor([c.task_reps[t]["z"] for t in cfg.run.source_tasks], dtype=torch.float32)
        log(f"task representations: reusing the stage computed in {path}")
        return model, reps, dict(c.config["info"], cached=str(path))
    model, reps, info = _train_task_representations(cfg, log)
    ckpt.save_checkpoint(path, config={"format": "mcrr-task-rep-cache", "info": info},
                         weights=model.state_dict(),
                         task_reps={t: {"z": reps[k].tolist(), "weights": None, "kind": "source"}
                                    for k, t in enumerate(cfg.run.source_tasks)},
                         provenance={"seeds": {"run": cfg.run.seed}})
    return model, reps, info


def _train_task_representations(cfg: TrainConfig, log=print) -> tuple[EntityForwardModel, torch.Tensor, dict]:
    """Stage 1: orthogonal source representations [K, task_dim] and the trained explainer."""
    tr, seed = cfg.task_rep, cfg.run.seed
    tasks = cfg.run.source_tasks
    reps = orthogonal_task_representations(len(tasks), cfg.model.task_dim, seed=seed)
    start = time.perf_counter()
    sources = {}
    for k, task in enumerate(tasks):
        sources[k] = TransitionSource(cfg.task_map(task), tr.explore_steps, seed + 1000 * k)
        log(f"task representations: {tr.explore_steps} exploratory steps of {task} collected "
            f"({time.perf_counter() - start:.0f} s)")
    torch.manual_seed(seed)
    model = make_explainer(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=tr.explainer_lr)
    rng = np.random.default_rng(seed)
    losses = {}
    for it in range(tr.explainer_iterations):
        batches = {k: src.sample(tr.explainer_batch, rng) for k, src in sources.items()}
        losses = train_explainer_step(model, opt, batches, reps)
        if (it + 1) % max(1, tr.explainer_iterations // 5) == 0:
            log(f"task representations: explainer iteration {it + 1}/{tr.explainer_iterations}, "
                f"forward-model loss {losses['total']:.4f}")
    return model, reps, {"explainer_loss": losses.get("total"), "seconds": time.perf_counter() - start}


def fit_unseen_task(model: EntityForwardModel, reps: torch.Tensor, task: str, cfg: TrainConfig, seed: int = 0,
                    log=print) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    """z_new = sum_i w_i z_i with w on the simplex, explainer frozen (MATTAR transfer)."""
    tr = cfg.task_rep
    log(f"transfer: collecting {tr.transfer_steps} exploratory steps of {task}")
    source = TransitionSource(cfg.task_map(task), tr.transfer_steps, seed + 7)
    rng = np.random.default_rng(seed)
    batches = [source.sample(tr.explainer_batch, rng) for _ in range(min(tr.transfer_iterations, 200))]
    log(f"transfer: fitting simplex weights for {task} ({tr.transfer_iterations} steps)")
    weights, z_new, history = fit_simplex_weights(model, reps, batches, steps=tr.transfer_iterations,
                                                  lr=tr.transfer_lr, seed=seed)
    return weights, z_new, history
