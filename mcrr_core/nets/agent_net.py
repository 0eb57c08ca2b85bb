"""Agent embedding network e_i^t = f_phi(o_i^t, a_i^{t-1}, e_i^{t-1}) (spec "Networks" 1).

One instance is shared by every agent of every task: nothing depends on the number of agents
N, enemies M or entities E = N-1+M. Per agent and timestep:

    own_in [18] = [obs_move, obs_own, prev_action] --own MLP-->      own   [H]
    entities [E, 14]                               --entity MLP-->   ent   [E, H]
    attention(query=own, keys/values=ent, mask)                  ->  rel   [H], weights [heads, E]
    GRU([own, rel], e^{t-1})                                     ->  e^t   [H]

Engineering: the attention reads only the current observation, never the recurrent state, so
``forward_sequence`` computes own/entity/relation representations for all T timesteps in one
batched pass and then runs a single ``nn.GRU`` call over time (batch B*N). ``step`` (acting)
is the same computation with T = 1, through the same code and the same GRU weights. The entity
MLP and the attention run on the present entity slots only (``packed_entities.py``): the
same numbers as on all E slots, at a quarter of the work on the M maps.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from mcrr_core.env import layout
from mcrr_core.nets.entity_attention import EntityAttention
from mcrr_core.nets.gru_sequence import gru_sequence
from mcrr_core.nets.packed_entities import PackedEntities, encode_entities


def mlp(in_dim: int, hidden_dim: int, out_dim: int, out_activation: bool = False) -> nn.Sequential:
    """Two-layer ReLU MLP ``in -> hidden -> out`` (optionally ReLU on the output too)."""
    layers: list[nn.Module] = [nn.Linear(in_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, out_dim)]
    if out_activation:
        layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class AgentNetOutput(NamedTuple):
    """Outputs of :class:`AgentNet`. Shapes for ``forward_sequence``; ``step`` drops the T dim."""

    embedding: torch.Tensor  # e_i^t            [B, T, N, H]
    hidden: torch.Tensor  # last GRU state   [B, N, H]   (== embedding[:, -1])
    entity_embedding: torch.Tensor | PackedEntities  # entity encodings [B, T, N, E, H] (keys
    # for targeted Q; AgentNet's are packed)
    attention: torch.Tensor  # weights          [B, T, N, heads, E]


class SequenceAgentNet(nn.Module):
    """Base of the agent networks: ``step`` (acting) is ``forward_sequence`` with T = 1, through
    the same code and weights, hence the same numbers as training sees."""

    def forward_sequence(self, own_in, entities, mask, h0=None) -> AgentNetOutput:
        raise NotImplementedError

    def step(
        self, own_in: torch.Tensor, entities: torch.Tensor, mask: torch.Tensor, h: torch.Tensor | None = None
    ) -> AgentNetOutput:
        """One timestep for acting: own_in [B, N, 18], entities [B, N, E, 14], mask [B, N, E],
        h [B, N, H] or None. Returns the outputs without the T dim (embedding [B, N, H], ...)."""
        out = self.forward_sequence(own_in.unsqueeze(1), entities.unsqueeze(1), mask.unsqueeze(1), h)
        ent = out.entity_embedding
        ent = ent.reshaped(ent.slots[:1] + ent.slots[2:]) if isinstance(ent, PackedEntities) else ent.squeeze(1)
        return AgentNetOutput(
            embedding=out.embedding.squeeze(1),
            hidden=out.hidden,
            entity_embedding=ent,
            attention=out.attention.squeeze(1),
        )


class AgentNet(SequenceAgentNet):
    """Shared, population-invariant recurrent agent network.

    Args:
        hidden: width H of every representation and of the GRU state (spec default 64).
        heads: attention heads (H must be divisible by it).
    """

    def __init__(self, hidden: int = 64, heads: int = 4):
        super().__init__()
        self.hidden = hidden
        self.heads = heads
        self.own_mlp = mlp(layout.AGENT_OWN_INPUT_DIM, hidden, hidden, out_activation=True)
        self.entity_mlp = mlp(layout.ENTITY_DIM, hidden, hidden, out_activation=True)
        self.attention = EntityAttention(
            query_dim=hidden, key_dim=hidden, embed_dim=hidden, heads=heads, out_dim=hidden
        )
        self.gru = nn.GRU(input_size=2 * hidden, hidden_size=hidden, batch_first=True)

    def forward_sequence(
        self, own_in: torch.Tensor, entities: torch.Tensor, mask: torch.Tensor, h0: torch.Tensor | None = None
    ) -> AgentNetOutput:
        """Run T timesteps at once.

        Args:
            own_in:   [B, T, N, AGENT_OWN_INPUT_DIM]
            entities: [B, T, N, E, ENTITY_DIM]
            mask:     [B, T, N, E] bool (obs_entity_mask; True = visible)
            h0:       [B, N, H] initial recurrent state, or None for zeros.
        """
        b, t, n = own_in.shape[:3]
        own = self.own_mlp(own_in)  # [B, T, N, H]
        ent = encode_entities(self.entity_mlp, entities, mask)  # [B, T, N, E, H] packed
        rel, weights = self.attention.forward_packed(own, ent, mask)  # [B, T, N, H], [B, T, N, h, E]
        x = torch.cat([own, rel], dim=-1)  # [B, T, N, 2H]

        # One GRU call over time with batch B*N: [B, T, N, 2H] -> [B*N, T, 2H].
        x = x.permute(0, 2, 1, 3).reshape(b * n, t, 2 * self.hidden)
        h = None if h0 is None else h0.reshape(b * n, self.hidden)
        seq, h_last = gru_sequence(self.gru, x, h)  # [B*N, T, H], [1, B*N, H]
        emb = seq.reshape(b, n, t, self.hidden).permute(0, 2, 1, 3)  # [B, T, N, H]
        return AgentNetOutput(
            embedding=emb, hidden=h_last.reshape(b, n, self.hidden), entity_embedding=ent, attention=weights
        )
