"""QMIX's TD loss on Q_tot with double Q, padding masks and truncation-aware bootstrapping."""

from __future__ import annotations

import torch


def double_q_next(q_online_next: torch.Tensor, q_target_next: torch.Tensor, avail_next: torch.Tensor) -> torch.Tensor:
    """Per-agent Q of the next step: argmax by the online net, value by the target net.

    q_*_next [B, T, N, A], avail_next [B, T, N, A] bool -> [B, T, N].
    """
    best = q_online_next.masked_fill(~avail_next, -torch.inf).argmax(-1, keepdim=True)
    return torch.gather(q_target_next, -1, best).squeeze(-1)


def td_targets(
    reward: torch.Tensor, terminated: torch.Tensor, q_tot_target_next: torch.Tensor, gamma: float
) -> torch.Tensor:
    """y_t = r_t + gamma * (1 - terminated_t) * Q_tot^target(s_{t+1}).

    A time-out is not terminal (terminated_t = 0), so it bootstraps from the observation after
    the last step. All [B, T].
    """
    return reward + gamma * (1.0 - terminated) * q_tot_target_next


def next_step_is_real(filled: torch.Tensor) -> torch.Tensor:
    """[B, T] bool: step t + 1 is a real step of the same episode (false at its last step)."""
    return torch.cat([filled[:, 1:], torch.zeros_like(filled[:, :1])], dim=1) > 0


def td_lambda_targets(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    q_tot_target_next: torch.Tensor,
    filled: torch.Tensor,
    gamma: float,
    td_lambda: float,
) -> torch.Tensor:
    """TD(lambda) targets (pymarl2's trick for hard SMAC maps), backward over each episode:

        y_t = r_t + gamma * (1 - terminated_t) * [(1 - lambda) * Q_next_t + lambda * y_{t+1}]

    where Q_next_t = Q_tot^target(s_{t+1}); at an episode's last real step (the next step is
    padding, or the buffer ends) y_t bootstraps from Q_next_t alone, so a time-out still
    bootstraps and a terminal step does not. lambda = 0 is ``td_targets``. All [B, T].
    """
    if td_lambda == 0.0:
        return td_targets(reward, terminated, q_tot_target_next, gamma)
    T = reward.shape[1]
    next_real = next_step_is_real(filled).to(reward.dtype)
    discount = gamma * (1.0 - terminated)
    # y_t = base_t + carry_t * y_{t+1}: everything but the recursion computed for all t at once
    # (base: the reward and the (1 - lambda) or full share of Q_next; carry: lambda's share of
    # y_{t+1}, 0 at an episode's last step), so the time loop is one fused op per step.
    base = (reward + discount * (1.0 - td_lambda * next_real) * q_tot_target_next).t().contiguous()  # [T, B]
    carry = (discount * td_lambda * next_real).t().contiguous()  # [T, B]
    targets = torch.empty_like(base)
    y_next = torch.zeros_like(base[0])
    for t in range(T - 1, -1, -1):
        y_next = torch.addcmul(base[t], carry[t], y_next, out=targets[t])
    return targets.t()


def time_outs_as_terminal(terminated: torch.Tensor, filled: torch.Tensor) -> torch.Tensor:
    """``terminated`` with every episode's last real step marked terminal, time-outs included
    (train.time_out_terminal): nothing is bootstrapped past an episode's end. SMAC and pymarl
    bootstrap through a time-out (the default); ending it anchors the value of a policy that
    runs out the clock at what it collected. All [B, T]."""
    last_real = (filled > 0) & ~next_step_is_real(filled)
    return torch.maximum(terminated, last_real.to(terminated.dtype))


def masked_td_error_sum(q_tot: torch.Tensor, targets: torch.Tensor, filled: torch.Tensor) -> torch.Tensor:
    """Sum of squared TD errors over real (filled) steps; padding contributes nothing. [B, T] -> []."""
    err = (q_tot - targets.detach()) * filled
    return (err**2).sum()


def masked_td_loss(q_tot: torch.Tensor, targets: torch.Tensor, filled: torch.Tensor) -> torch.Tensor:
    """Mean squared TD error over real (filled) steps. [B, T] -> []."""
    return masked_td_error_sum(q_tot, targets, filled) / filled.sum().clamp_min(1.0)
