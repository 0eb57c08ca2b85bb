"""Collects whole episodes from a batched simulator with an epsilon-greedy MCRR policy.

The B copies run continuously (the simulator resets finished copies itself); each copy writes
its current episode into a staging slot and hands it to the replay buffer when it ends.
"""

from __future__ import annotations

import numpy as np
import torch

from ..env.combat_env import CombatEnv, Observation
from ..env.layout import MOVE_N, N_BASIC_ACTIONS
from ..env.scripted import random_legal, random_legal_actions
from .device import module_device, to_device
from .episode_buffer import EpisodeBuffer
from .model import MCRRModel, chosen_q


def obs_tensors(obs: Observation, device: torch.device | None = None) -> dict[str, torch.Tensor]:
    """The observation's arrays as tensors (moved to ``device`` when given)."""
    tensors = {k: torch.from_numpy(v) for k, v in obs.arrays().items()}
    return tensors if device is None else to_device(tensors, device)


def epsilon_greedy(q: torch.Tensor, avail: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """q [B, N, A] (on any device; moved to the CPU once), avail [B, N, A] bool -> actions [B, N] int64."""
    q = q.cpu().masked_fill(~torch.from_numpy(avail), -torch.inf)
    greedy = q.argmax(-1).numpy()
    if epsilon <= 0:
        return greedy
    random_actions = random_legal_actions(avail, rng)
    explore = rng.random(greedy.shape) < epsilon
    return np.where(explore, random_actions, greedy)


class EpisodeCollector:
    def __init__(self, env: CombatEnv, rng: np.random.Generator):
        self.env = env
        self.rng = rng
        B, T = env.batch_size, env.limit
        example = env._empty_obs().arrays()
        self.stage_obs = {k: np.zeros((B, T + 1) + v.shape[1:], v.dtype) for k, v in example.items()}
        self.stage_actions = np.zeros((B, T, env.n_agents), np.int64)
        self.stage_reward = np.zeros((B, T), np.float32)
        self.t = np.zeros(B, np.int64)
        self.hidden: torch.Tensor | None = None
        self.slot_entity = torch.from_numpy(env.slot_entity)
        self.rows = np.arange(B)
        self._write_obs(env.reset(), self.rows)

    def _write_obs(self, obs: Observation, rows: np.ndarray) -> None:
        for k, v in obs.arrays().items():
            self.stage_obs[k][rows, self.t[rows]] = v[rows]

    @torch.no_grad()
    def collect(
        self,
        model: MCRRModel | None,
        z_task: torch.Tensor | None,
        epsilon: float,
        n_episodes: int,
        buffer: EpisodeBuffer | None = None,
    ) -> dict:
        """Run until n_episodes episodes have finished; returns their stats.
        model None: uniformly random legal actions (the exploratory policy)."""
        env = self.env
        won, returns, lengths = [], [], []
        steps = 0
        while len(won) < n_episodes:
            obs = env.last_obs
            if model is None:
                actions = random_legal(obs, self.rng)
            else:
                device = module_device(model)
                z_task = None if z_task is None else z_task.to(device)
                hidden = None if self.hidden is None else self.hidden.to(device)  # a resumed state is on the CPU
                out = model.agent_step(obs_tensors(obs, device), self.slot_entity.to(device), z_task, hidden)
                actions = epsilon_greedy(out.q, obs.avail_actions, epsilon, self.rng)
                self.hidden = out.hidden
            res = env.step(actions)
            steps += env.batch_size
            self.stage_actions[self.rows, self.t] = actions
            self.stage_reward[self.rows, self.t] = res.reward
            self.t += 1
            done = res.done
            if done.any():
                self._write_obs(res.final_obs, self.rows[done])
                for b in np.nonzero(done)[0]:
                    length = int(self.t[b])
                    if buffer is not None:
                        buffer.add(
                            {k: v[b] for k, v in self.stage_obs.items()},
                            self.stage_actions[b],
                            self.stage_reward[b],
                            bool(res.terminated[b]),
                            bool(res.won[b]),
                            length,
                        )
                    won.append(bool(res.won[b]))
                    returns.append(float(res.episode_return[b]))
                    lengths.append(length)
                self.t[done] = 0
                if self.hidden is not None:
                    self.hidden[torch.from_numpy(done).to(self.hidden.device)] = 0.0
            self._write_obs(res.obs, self.rows)
        return {
            "episodes": len(won),
            "env_steps": steps,
            "win_rate": float(np.mean(won)),
            "return": float(np.mean(returns)),
            "length": float(np.mean(lengths)),
        }


ACTION_KINDS = ("stop", "move", "target")  # STOP; MOVE_N..MOVE_W; attack or heal an entity


def action_kind(actions: np.ndarray) -> np.ndarray:
    """0 stop (or no-op), 1 move, 2 targeted (attack / heal), per action index."""
    return np.where(actions < MOVE_N, 0, np.where(actions < N_BASIC_ACTIONS, 1, 2))


@torch.no_grad()
def evaluate_greedy(
    model: MCRRModel,
    env: CombatEnv,
    z_task: torch.Tensor | None,
    gamma: float = 0.99,
    epsilon: float = 0.0,
    seed: int = 0,
) -> dict:
    """Each of the env's B copies plays one greedy episode from a fresh reset (epsilon > 0:
    epsilon-greedy as training collects, random legal actions drawn from `seed`). Besides win
    rate, return and length: the share of episodes that ended by time-out (the map's step
    limit; where it is 0, `train.time_out_terminal` changes nothing on that map), the share
    of each action kind over the living agents' steps (a policy that stops fighting shows as
    move-heavy, see docs/design.md, "Diverging values"), and the mixer's Q_tot of the first state and
    action beside the discounted return the episode got from there (a value far above it is
    an overestimate; past a time-out the value may also count what the episode would have
    gone on to win, so a gap of up to gamma^limit is honest), and the largest return an
    episode can bring, which no honest value passes."""
    obs = env.reset()
    device = module_device(model)
    slot_entity = torch.from_numpy(env.slot_entity).to(device)
    z_task = None if z_task is None else z_task.to(device)
    B = env.batch_size
    finished = np.zeros(B, bool)
    won = np.zeros(B, bool)
    timed_out = np.zeros(B, bool)
    ret = np.zeros(B)
    discounted = np.zeros(B)
    discount = 1.0
    length = np.zeros(B, np.int64)
    kind_counts = np.zeros(len(ACTION_KINDS))
    hidden = None
    q_tot_start = None
    rng = np.random.default_rng(seed)
    while not finished.all():
        tensors = obs_tensors(obs, device)
        out = model.agent_step(tensors, slot_entity, z_task, hidden)
        hidden = out.hidden
        actions = epsilon_greedy(out.q, obs.avail_actions, epsilon, rng)
        if q_tot_start is None:
            q_tot_start = model.mix(chosen_q(out.q, torch.from_numpy(actions).to(device)), tensors, out.role)[0]  # [B]
        acting = obs.ally_alive & ~finished[:, None]  # [B, N]
        kind_counts += np.bincount(action_kind(actions[acting]), minlength=len(ACTION_KINDS))
        res = env.step(actions)
        discounted += np.where(finished, 0.0, discount * res.reward)
        discount *= gamma
        newly = res.done & ~finished
        won[newly] = res.won[newly]
        timed_out[newly] = res.truncated[newly]
        ret[newly] = res.episode_return[newly]
        length[newly] = res.episode_length[newly]
        finished |= res.done
        obs = res.obs
    shares = kind_counts / max(1.0, kind_counts.sum())
    return {
        "win_rate": float(won.mean()),
        "return": float(ret.mean()),
        "length": float(length.mean()),
        "time_out_rate": float(timed_out.mean()),
        "q_tot_start": round(float(q_tot_start.mean()), 4),
        "discounted_return": round(float(discounted.mean()), 4),
        "return_bound": env.max_scaled_return,
        "episodes": int(B),
        "action_share": dict(zip(ACTION_KINDS, shares.round(4).tolist())),
    }
