"""Task representations and transfer to unseen tasks (MATTAR stage of MCRR).

* ``orthogonal_task_representations``: the fixed source-task representations, orthogonal unit
  vectors (Algorithm A1, line 1).
* ``train_explainer_step``: one iteration of lines 5-11: for each source task, one optimiser
  step of the forward-model (representation explainer) loss with that task's representation
  held fixed.
* ``fit_simplex_weights``: transfer. The explainer is frozen and the new task's representation
  is ``z_new = sum_k w_k z_k`` with ``w = softmax(logits)`` on the simplex; only the logits are
  learnt, by minimising the forward-model loss on the new task's transitions. ``w`` says which
  source tasks the new one resembles.

The model is duck-typed: anything with ``loss(batch, z_task) -> {"total": scalar, ...}``
(``mcrr_core.nets.forward_model.EntityForwardModel``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import torch
from torch import nn


def orthogonal_task_representations(n_tasks: int, dim: int, seed: int = 0) -> torch.Tensor:
    """[n_tasks, dim] float32 with orthonormal rows (a random orthonormal frame, seeded)."""
    if n_tasks < 1:
        raise ValueError(f"n_tasks must be >= 1, got {n_tasks}")
    if dim < n_tasks:
        raise ValueError(
            f"cannot make {n_tasks} orthogonal task representations in dimension {dim}: "
            f"need dim >= n_tasks")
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
