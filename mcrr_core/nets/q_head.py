"""Individual Q-network head (spec "Networks" 3): Q_i(e_i, z_i, z_task, .) over SMAC's actions.

    x = [e_i, z_i (use_role), z_task (use_task)]  --MLP-->  u_i [H]
    Q_basic(i)     = Linear(u_i)                                          [6]
    Q_entity(i, j) = (P_q u_i) . (P_k ent_ij) / sqrt(H)                   [E]
                   (computed as (P_k^T P_q u_i) . ent_ij + (P_q u_i) . b_k)
    Q(i, 6 + s)    = Q_entity(i, slot_entity[i, s])  (UNAVAILABLE_Q where slot_entity = -1)

The targeted part scores each entity from its own embedding, so the number of targeted actions
follows the number of entities, and permuting the entity list permutes Q_entity (equivariance);
``slot_entity`` then places the entity scores in the env's fixed action layout.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from mcrr_core.env import layout
from mcrr_core.nets.packed_entities import PackedEntities, row_dot

# Q-value written into target slots that address no entity (slot_entity == -1). Such actions are
# never available; the large finite value keeps argmax/max well-defined without producing inf.
UNAVAILABLE_Q = -1e9


class QHead(nn.Module):
    """Shared, population-invariant Q head.

    Args:
        hidden: width H of the agent embedding e, entity embeddings and the head's hidden vector.
        role_dim: width of z (used when ``use_role``).
        task_dim: width of the task representation z_task (used when ``use_task``).
        use_role: concatenate the role representation z_i to the input (variants mcrr, no_role).
        use_task: concatenate the task representation (variants mcrr, no_role, mattar).
    """

    def __init__(
        self, hidden: int = 64, role_dim: int = 32, task_dim: int = 8, use_role: bool = True, use_task: bool = True
    ):
        super().__init__()
        self.hidden, self.role_dim, self.task_dim = hidden, role_dim, task_dim
        self.use_role, self.use_task = use_role, use_task
        in_dim = hidden + (role_dim if use_role else 0) + (task_dim if use_task else 0)
        self.trunk = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU())
        self.basic = nn.Linear(hidden, layout.N_BASIC_ACTIONS)
        self.target_query = nn.Linear(hidden, hidden)
        self.target_key = nn.Linear(hidden, hidden)

    def _input(self, e: torch.Tensor, z: torch.Tensor | None, z_task: torch.Tensor | None) -> torch.Tensor:
        """[e, z, z_task] -> [..., N, in_dim]; z_task may be [task_dim] or any shape
        broadcastable to [..., N, task_dim] (e.g. [B, 1, 1, task_dim] for e [B, T, N, H])."""
        parts = [e]
        if self.use_role != (z is not None):
            raise ValueError(f"use_role={self.use_role} but z is {'missing' if z is None else 'given'}")
        if self.use_task != (z_task is not None):
            raise ValueError(f"use_task={self.use_task} but z_task is {'missing' if z_task is None else 'given'}")
        if z is not None:
            parts.append(z)
        if z_task is not None:
            parts.append(torch.broadcast_to(z_task, (*e.shape[:-1], self.task_dim)))
        return torch.cat(parts, dim=-1)

    def q_parts(
        self,
        e: torch.Tensor,
        entity_embedding: torch.Tensor,
        z: torch.Tensor | None = None,
        z_task: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q for basic actions [..., N, 6] and for targeting each entity [..., N, E].

        Args:
            e: [..., N, H] agent embeddings; entity_embedding: [..., N, E, H], dense or
                packed (``PackedEntities``, from AgentNet);
            z: [..., N, role_dim] or None; z_task: see ``_input`` or None.
        """
        u = self.trunk(self._input(e, z, z_task))  # [..., N, H]
        q_basic = self.basic(u)  # [..., N, 6]
        query = self.target_query(u)  # [..., N, H]
        # query . (W_k ent + b_k) = (W_k^T query) . ent + query . b_k: exact, and the keys
        # [..., N, E, H] are never built (that Linear and its backward were a fifth of an update).
        lead, n_ent = entity_embedding.shape[:-2], entity_embedding.shape[-2]
        query_fold = query @ self.target_key.weight  # [..., N, H_ent]
        bias = query @ self.target_key.bias  # [..., N]
        if isinstance(entity_embedding, PackedEntities):
            scores = self._packed_scores(query_fold.reshape(-1, query_fold.shape[-1]), entity_embedding)
        else:
            ent = entity_embedding.reshape(-1, n_ent, entity_embedding.shape[-1])  # [R, E, H_ent]
            scores = torch.bmm(ent, query_fold.reshape(-1, query_fold.shape[-1], 1))  # [R, E, 1]
        q_entity = (scores.reshape(*lead, n_ent) + bias.unsqueeze(-1)) / math.sqrt(self.hidden)
        return q_basic, q_entity

    @staticmethod
    def _packed_scores(query_fold: torch.Tensor, ent: PackedEntities) -> torch.Tensor:
        """query_fold [R, H_ent] . the entity embeddings of each row's E slots -> [R, E]: the
        present slots from their values, the empty ones from ``fill`` (one number per row)."""
        present = row_dot(ent.values, query_fold, ent.row)  # [P]
        empty = query_fold @ ent.fill  # [R]
        n_ent = ent.slots[-1]
        return empty.unsqueeze(-1).expand(-1, n_ent).reshape(-1).index_copy(0, ent.index, present).view(-1, n_ent)

    @staticmethod
    def to_action_layout(q_basic: torch.Tensor, q_entity: torch.Tensor, slot_entity: torch.Tensor) -> torch.Tensor:
        """Place entity scores into the env's action layout.

        Args:
            q_basic [..., N, 6], q_entity [..., N, E],
            slot_entity [N, S] int64 (or broadcastable to [..., N, S]); -1 = no entity.
        Returns:
            Q [..., N, 6 + S]; slots with slot_entity == -1 hold UNAVAILABLE_Q.
        """
        slots = torch.broadcast_to(slot_entity, (*q_entity.shape[:-1], slot_entity.shape[-1]))
        q_slots = torch.gather(q_entity, -1, slots.clamp_min(0))  # [..., N, S]
        q_slots = q_slots.masked_fill(slots < 0, UNAVAILABLE_Q)
        return torch.cat([q_basic, q_slots], dim=-1)

    def forward(
        self,
        e: torch.Tensor,
        entity_embedding: torch.Tensor,
        slot_entity: torch.Tensor,
        z: torch.Tensor | None = None,
        z_task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Q-values in the env's action layout: [..., N, 6 + S] (see ``q_parts``)."""
        q_basic, q_entity = self.q_parts(e, entity_embedding, z, z_task)
        return self.to_action_layout(q_basic, q_entity, slot_entity)
