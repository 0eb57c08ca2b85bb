"""One source task of a training run: its simulators, episode collector and replay buffer."""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from ..env.combat_env import CombatEnv
from .collector import EpisodeCollector
from .config import TrainConfig
from .episode_buffer import EpisodeBuffer


class TaskSlot:
    """Everything one source task owns during training."""

    def __init__(self, index: int, name: str, cfg: TrainConfig):
        self.index, self.name = index, name
        seed = cfg.run.seed * 7919 + 101 * index
        self.env = CombatEnv(cfg.task_map(name), batch_size=cfg.train.envs_per_task, seed=seed)
        self.collector = EpisodeCollector(self.env, np.random.default_rng(seed + 1))
        self.buffer = EpisodeBuffer(self.env, cfg.train.buffer_episodes)
        self.slot_entity = torch.from_numpy(self.env.slot_entity)
        self.env_steps = 0
        self.recent_wins: deque = deque(maxlen=64)

    def state_tensors(self) -> dict[str, torch.Tensor]:
        c = self.collector
        out = {f"env.{k}": torch.from_numpy(v) for k, v in self.env.state_arrays().items()}
        out.update({f"stage.{k}": torch.from_numpy(v.copy()) for k, v in c.stage_obs.items()})
        out.update(
            {
                "stage.actions": torch.from_numpy(c.stage_actions.copy()),
                "stage.reward": torch.from_numpy(c.stage_reward.copy()),
                "stage.t": torch.from_numpy(c.t.copy()),
            }
        )
        if c.hidden is not None:
            out["stage.hidden"] = c.hidden.clone()
        return out

    def load_state_tensors(self, t: dict[str, torch.Tensor]) -> None:
        c = self.collector
        self.env.load_state_arrays({k[4:]: v.numpy() for k, v in t.items() if k.startswith("env.")})
        for k in c.stage_obs:
            c.stage_obs[k][:] = t[f"stage.{k}"].numpy()
        c.stage_actions[:] = t["stage.actions"].numpy()
        c.stage_reward[:] = t["stage.reward"].numpy()
        c.t[:] = t["stage.t"].numpy()
        c.hidden = t["stage.hidden"].clone() if "stage.hidden" in t else None
