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

import torch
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


def present_slots(entities: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """entities [..., E, F], mask [..., E] bool -> [P] flat positions of the present slots."""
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
