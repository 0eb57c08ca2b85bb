"""Replay buffer of whole episodes for one task (pymarl style), stored as NumPy arrays.

Episode slot k holds observations at t = 0..length (the last one is the observation after the
final step, needed to bootstrap through a time-out), and actions, rewards and flags at
t = 0..length-1. Sampling trims the batch to its longest episode, and ``batches`` splits a
sample into chunks of similar length, each trimmed to its own longest episode.
Entity features are kept in float16 (values are normalised to [-1, 1]) to fit several tasks'
buffers in memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..env.combat_env import CombatEnv

OBS_STORAGE_DTYPE = {"obs_entities": np.float16}


# Fixed cost of running one more chunk through the networks, in episode-steps of padded work
# (Python and kernel-launch overhead of a forward and backward pass; measured ~15-20 ms on one
# core against ~0.15-0.3 ms per episode-step on the M maps).
CHUNK_OVERHEAD_STEPS = 64


def length_chunks(lengths: np.ndarray, max_chunks: int, overhead: int = CHUNK_OVERHEAD_STEPS) -> list[np.ndarray]:
    """Split episodes into at most ``max_chunks`` groups to minimise the padded work
    sum over groups of (episodes x longest length + overhead). Returns index arrays into
    ``lengths`` (positions, not buffer slots), longest group first. Exact: dynamic programming
    over the episodes sorted by length (a best split is always contiguous in that order)."""
    order = np.argsort(-lengths, kind="stable")  # longest first
    sorted_len = lengths[order]
    n = len(order)
    k_max = max(1, min(max_chunks, n))
    inf = float("inf")
    # best[k][j]: least cost of covering the first j episodes with k groups; cut[k][j]: where
    # the last group starts. A group [i, j) costs (j - i) * sorted_len[i] + overhead.
    best = [[inf] * (n + 1) for _ in range(k_max + 1)]
    cut = [[0] * (n + 1) for _ in range(k_max + 1)]
    best[0][0] = 0.0
    for k in range(1, k_max + 1):
        for j in range(1, n + 1):
            for i in range(k - 1, j):
                cost = best[k - 1][i] + (j - i) * float(sorted_len[i]) + overhead
                if cost < best[k][j]:
                    best[k][j], cut[k][j] = cost, i
    k = min(range(1, k_max + 1), key=lambda kk: best[kk][n])
    groups, j = [], n
    while k > 0:
        i = cut[k][j]
        groups.append(order[i:j])
        j, k = i, k - 1
    return groups[::-1]


@dataclass
class EpisodeBatch:
    """B episodes, T = longest length in the batch. Observation tensors are [B, T+1, ...]."""

    obs: dict[str, torch.Tensor]  # Observation fields, time-major after the batch dim
    actions: torch.Tensor  # [B, T, N] int64
    reward: torch.Tensor  # [B, T] float32
    terminated: torch.Tensor  # [B, T] float32: 1 at a terminal step (win/loss/draw)
    filled: torch.Tensor  # [B, T] float32: 1 on real steps, 0 on padding
    won: torch.Tensor  # [B] bool
    length: torch.Tensor  # [B] int64

    def to(self, device: torch.device) -> EpisodeBatch:
        """The batch on ``device`` (itself where it is there already: no copy on the CPU)."""
        if self.actions.device == device:
            return self
        return EpisodeBatch(
            obs={k: v.to(device) for k, v in self.obs.items()},
            actions=self.actions.to(device),
            reward=self.reward.to(device),
            terminated=self.terminated.to(device),
            filled=self.filled.to(device),
            won=self.won.to(device),
            length=self.length.to(device),
        )


class EpisodeBuffer:
    def __init__(self, env: CombatEnv, capacity: int):
        self.capacity = capacity
        self.max_len = env.limit
        example = env._empty_obs()
        T = self.max_len
        self.obs = {
            k: np.zeros((capacity, T + 1) + v.shape[1:], OBS_STORAGE_DTYPE.get(k, v.dtype))
            for k, v in example.arrays().items()
        }
        self.actions = np.zeros((capacity, T, env.n_agents), np.int16)
        self.reward = np.zeros((capacity, T), np.float32)
        self.terminated = np.zeros((capacity, T), np.bool_)
        self.length = np.zeros(capacity, np.int64)
        self.won = np.zeros(capacity, np.bool_)
        self.next_slot = 0
        self.size = 0
        self.episodes_added = 0

    def add(
        self,
        obs: dict[str, np.ndarray],
        actions: np.ndarray,
        reward: np.ndarray,
        terminated: bool,
        won: bool,
        length: int,
    ) -> None:
        """One episode: obs[k] [length+1, ...], actions [length, N], reward [length]."""
        k = self.next_slot
        for name, arr in obs.items():
            self.obs[name][k, : length + 1] = arr[: length + 1]
            self.obs[name][k, length + 1 :] = 0
        self.actions[k, :length] = actions[:length]
        self.actions[k, length:] = 0
        self.reward[k, :length] = reward[:length]
        self.reward[k, length:] = 0
        self.terminated[k] = False
        self.terminated[k, length - 1] = terminated
        self.length[k] = length
        self.won[k] = won
        self.next_slot = (k + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.episodes_added += 1

    def sample_indices(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.choice(self.size, size=n, replace=self.size < n)

    def batches(self, idx: np.ndarray, max_chunks: int, overhead: int = CHUNK_OVERHEAD_STEPS) -> list[EpisodeBatch]:
        """The episodes ``idx`` as up to ``max_chunks`` batches of similar length (see
        ``length_chunks``); together they are the same sample as ``batch(idx)``."""
        return [self.batch(idx[part]) for part in length_chunks(self.length[idx], max_chunks, overhead)]

    def batch(self, idx: np.ndarray) -> EpisodeBatch:
        T = int(self.length[idx].max())
        obs = {
            name: torch.from_numpy(
                arr[idx, : T + 1].astype(np.float32) if arr.dtype == np.float16 else arr[idx, : T + 1]
            )
            for name, arr in self.obs.items()
        }
        steps = np.arange(T)[None, :]
        return EpisodeBatch(
            obs=obs,
            actions=torch.from_numpy(self.actions[idx, :T].astype(np.int64)),
            reward=torch.from_numpy(self.reward[idx, :T]),
            terminated=torch.from_numpy(self.terminated[idx, :T].astype(np.float32)),
            filled=torch.from_numpy((steps < self.length[idx, None]).astype(np.float32)),
            won=torch.from_numpy(self.won[idx]),
            length=torch.from_numpy(self.length[idx]),
        )

    # ---- persistence (resumable checkpoints)
    def state_tensors(self) -> dict[str, torch.Tensor]:
        n = self.size
        out = {f"obs.{k}": torch.from_numpy(np.ascontiguousarray(v[:n])) for k, v in self.obs.items()}
        out.update(
            actions=torch.from_numpy(self.actions[:n].copy()),
            reward=torch.from_numpy(self.reward[:n].copy()),
            terminated=torch.from_numpy(self.terminated[:n].copy()),
            length=torch.from_numpy(self.length[:n].copy()),
            won=torch.from_numpy(self.won[:n].copy()),
            counters=torch.tensor([self.next_slot, self.size, self.episodes_added], dtype=torch.int64),
        )
        return out

    def load_state_tensors(self, t: dict[str, torch.Tensor]) -> None:
        self.next_slot, self.size, self.episodes_added = (int(x) for x in t["counters"])
        n = self.size
        for k in self.obs:
            self.obs[k][:n] = t[f"obs.{k}"].numpy()
        self.actions[:n] = t["actions"].numpy()
        self.reward[:n] = t["reward"].numpy()
        self.terminated[:n] = t["terminated"].numpy()
        self.length[:n] = t["length"].numpy()
        self.won[:n] = t["won"].numpy()
