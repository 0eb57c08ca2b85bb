"""Entity sets stored packed: the embeddings of the entities an agent observes, without the
empty slots.

An observation holds E entity slots per agent, but most are empty at any step: an entity out
of sight or dead has an all-zero feature row and is masked (on the M maps under random play a
quarter of the slots are visible, and every slot of a dead agent's or of a padding step's row is
empty). The entity MLP of an all-zero row is one constant vector, ``fill``; so the dense
[..., E, H] embeddings are exactly ``values`` at the present slots and ``fill`` elsewhere, and
the networks compute on the present slots alone:

* the agent network's attention gives an empty (masked) slot weight 0: its key never counts;
* the Q head's score of an empty slot is ``query . fill``, the same for every empty slot of a
  row; an empty slot's action is never available (availability needs a visible target), so
  the TD loss never reads it, but the scores are still the dense network's numbers.

A slot is present when its feature row has a nonzero entry or it is visible (``mask``), so a
visible entity whose features happen to be all zero still counts as a key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numba import njit
from torch import nn


@dataclass
class PackedEntities:
    values: torch.Tensor  # [P, H] embeddings of the present slots, in row-major slot order
    fill: torch.Tensor  # [H] embedding of an empty slot (all-zero features)
    index: torch.Tensor  # [P] int64: flat position of each present slot in rows * E
    row: torch.Tensor  # [P] int64: its row (index // E), the (..., agent) it belongs to
    slots: tuple[int, ...]  # (..., E): the dense layout without the width

    @property
    def shape(self) -> torch.Size:
        """The dense tensor's shape (..., E, H)."""
        return torch.Size((*self.slots, self.values.shape[-1]))

    @property
    def n_rows(self) -> int:
        return math.prod(self.slots[:-1])

    def reshaped(self, slots: tuple[int, ...]) -> PackedEntities:
        """The same slots under another leading shape of as many rows (e.g. a T = 1 dim dropped)."""
        return PackedEntities(self.values, self.fill, self.index, self.row, tuple(slots))

    def dense(self) -> torch.Tensor:
        """[..., E, H]: ``values`` at the present slots, ``fill`` at the empty ones."""
        width = self.values.shape[-1]
        flat = self.fill.expand(math.prod(self.slots), width).contiguous()
        return flat.index_copy(0, self.index, self.values).reshape(*self.slots, width)


@njit(cache=True)
def _present_index(entities, mask):
    """entities [S, F], mask [S] bool -> the slots with a nonzero feature or visible, ascending."""
    n_slots, n_features = entities.shape
    index = np.empty(n_slots, np.int64)
    count = 0
    for s in range(n_slots):
        present = mask[s]
        f = 0
        while not present and f < n_features:
            present = entities[s, f] != 0
            f += 1
        if present:
            index[count] = s
            count += 1
    return index[:count]


def present_slots(entities: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """entities [..., E, F], mask [..., E] bool -> [P] flat positions of the present slots."""
    if entities.device.type == "cpu":  # one compiled pass instead of abs, sum, compare, or, nonzero
        flat = entities.detach().reshape(-1, entities.shape[-1]).contiguous().numpy()
        return torch.from_numpy(_present_index(flat, mask.reshape(-1).bool().contiguous().numpy()))
    present = (entities.abs().sum(-1) > 0) | mask.bool()  # (a sum: faster than any() on CPU)
    return present.reshape(-1).nonzero().squeeze(-1)


def encode_entities(mlp: nn.Module, entities: torch.Tensor, mask: torch.Tensor) -> PackedEntities:
    """The entity MLP on the present slots only: entities [..., E, F], mask [..., E] ->
    PackedEntities equal to ``mlp(entities)`` (see the module doc)."""
    n_slots = entities.shape[-2]
    index = present_slots(entities, mask)
    features = entities.reshape(-1, entities.shape[-1])
    values = mlp(features.index_select(0, index))  # [P, H]
    fill = mlp(features.new_zeros(1, features.shape[-1])).squeeze(0)  # [H]
    return PackedEntities(
        values, fill, index, torch.div(index, n_slots, rounding_mode="floor"), tuple(entities.shape[:-1])
    )


@njit(cache=True)
def _row_dot_forward(values, query, row, out):
    for p in range(values.shape[0]):
        r = row[p]
        s = np.float32(0.0)
        for d in range(values.shape[1]):
            s += values[p, d] * query[r, d]
        out[p] = s


@njit(cache=True)
def _row_dot_backward(values, query, row, g_out, g_values, g_query):
    for p in range(values.shape[0]):
        r = row[p]
        g = g_out[p]
        for d in range(values.shape[1]):
            g_values[p, d] = g * query[r, d]
            g_query[r, d] += g * values[p, d]


class _RowDot(torch.autograd.Function):
    @staticmethod
    def forward(ctx, values, query, row):
        out = np.empty(values.shape[0], np.float32)
        _row_dot_forward(_np(values), _np(query), _np(row), out)
        ctx.save_for_backward(values, query, row)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, g_out):
        values, query, row = ctx.saved_tensors
        g_values = np.empty(tuple(values.shape), np.float32)
        g_query = np.zeros(tuple(query.shape), np.float32)
        _row_dot_backward(_np(values), _np(query), _np(row), _np(g_out), g_values, g_query)
        return torch.from_numpy(g_values), torch.from_numpy(g_query), None


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def row_dot(values: torch.Tensor, query: torch.Tensor, row: torch.Tensor) -> torch.Tensor:
    """values [P, H], query [R, H], row [P] -> [P]: values[p] . query[row[p]]. On CPU float32
    one compiled loop each way (no [P, H] gather of the queries and its backward)."""
    if values.device.type == "cpu" and values.dtype == torch.float32 and query.dtype == torch.float32:
        return _RowDot.apply(values, query, row)
    return (values * query.index_select(0, row)).sum(-1)
