"""UPDeT's agent network (Hu et al., ICLR 2021): the paper's UPDeT-b / UPDeT-m baselines.

A transformer over the observation's entities with the recurrent state as one more token;
nothing depends on N, M or E, and no token carries a position, so the network runs on every
task of every series and permuting the entities permutes their outputs. Per agent, timestep:

    own     [H] = own_mlp([obs_move, obs_own, prev_action])      token 0
    ent_j   [H] = entity_mlp(entity_j)                           tokens 1..E
    hidden  [H] = h^{t-1}                                         token E+1
    X [E+2, H] --`depth` post-norm transformer blocks, self-attention with invisible
                 entities masked as keys-->  Y [E+2, H]
    h^t = e_i^t        = Y[E+1]       the recurrent state and the agent embedding
    entity_embedding_j = Y[1 + j]     policy decoupling: the Q of targeting entity j reads
                                      entity j's own output token (through ``QHead``)
    attention          = the last block's weights of the hidden token on the entity tokens
                         [heads, E] (the rest of its mass is on the own and hidden tokens)

UPDeT reads the basic-action values from the own token and one value per enemy token through
a linear layer; here both go through the shared ``QHead`` (basic actions from e_i^t, targeted
actions scored against the entity output tokens), so the variants differ only in the agent
network. The recurrent state enters the attention, so time is a loop (no batched pass over T
as in ``AgentNet``): the network is several times slower to train than the GRU one.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from mcrr_core.env import layout
from mcrr_core.nets.agent_net import AgentNetOutput, SequenceAgentNet, mlp


class TransformerBlock(nn.Module):
    """Post-norm block: x + SelfAttention(x) -> LayerNorm -> + FFN -> LayerNorm.

    forward(x [R, S, H], key_valid [R, S] bool) -> (y [R, S, H], weights [R, heads, S, S])."""

    def __init__(self, hidden: int, heads: int, ff_mult: int = 4):
        super().__init__()
        if hidden % heads != 0:
            raise ValueError(f"hidden={hidden} not divisible by heads={heads}")
        self.heads, self.head_dim = heads, hidden // heads
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.out = nn.Linear(hidden, hidden)
        self.norm1 = nn.LayerNorm(hidden)
        self.ff = nn.Sequential(nn.Linear(hidden, ff_mult * hidden), nn.ReLU(), nn.Linear(ff_mult * hidden, hidden))
        self.norm2 = nn.LayerNorm(hidden)

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, s, hid = x.shape
        q, k, v = self.qkv(x).view(r, s, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)  # [R, h, S, dh]
        logits = q @ k.transpose(-1, -2) / math.sqrt(self.head_dim)  # [R, h, S, S]
        valid = key_valid[:, None, None, :]  # [R, 1, 1, S]
        logits = logits.masked_fill(~valid, torch.finfo(logits.dtype).min)
        weights = torch.softmax(logits, dim=-1) * valid  # 0 on masked keys
        attended = (weights @ v).transpose(1, 2).reshape(r, s, hid)  # [R, S, H]
        x = self.norm1(x + self.out(attended))
        return self.norm2(x + self.ff(x)), weights


class TransformerAgentNet(SequenceAgentNet):
    """UPDeT-style shared agent network with the interface of ``AgentNet``.

    Args:
        hidden: token width H (= recurrent state and embedding width).
        heads: attention heads per block.
        depth: transformer blocks (UPDeT uses 2).
    """

    def __init__(self, hidden: int = 64, heads: int = 4, depth: int = 2):
        super().__init__()
        self.hidden, self.heads = hidden, heads
        self.own_mlp = mlp(layout.AGENT_OWN_INPUT_DIM, hidden, hidden, out_activation=True)
        self.entity_mlp = mlp(layout.ENTITY_DIM, hidden, hidden, out_activation=True)
        self.blocks = nn.ModuleList(TransformerBlock(hidden, heads) for _ in range(depth))

    def forward_sequence(
        self, own_in: torch.Tensor, entities: torch.Tensor, mask: torch.Tensor, h0: torch.Tensor | None = None
    ) -> AgentNetOutput:
        """own_in [B, T, N, 18], entities [B, T, N, E, 14], mask [B, T, N, E] bool, h0 [B, N, H]
        or None -> AgentNetOutput with [B, T, N, ...] tensors (see ``AgentNet``)."""
        b, t, n, e = mask.shape
        own = self.own_mlp(own_in)  # [B, T, N, H]
        ent = self.entity_mlp(entities)  # [B, T, N, E, H]
        always = torch.ones(b, t, n, 1, dtype=torch.bool, device=mask.device)
        key_valid = torch.cat([always, mask.bool(), always], dim=-1)  # [B, T, N, E+2]
        h = own.new_zeros(b * n, self.hidden) if h0 is None else h0.reshape(b * n, self.hidden)
        hidden_out, entity_out, attention = [], [], []
        # unbind, not own[:, step]: each indexing's backward would zero-fill the whole sequence
        own_steps, ent_steps = own.unbind(1), ent.unbind(1)
        for step in range(t):
            x = torch.cat(
                [
                    own_steps[step].reshape(b * n, 1, self.hidden),
                    ent_steps[step].reshape(b * n, e, self.hidden),
                    h.unsqueeze(1),
                ],
                dim=1,
            )  # [B*N, E+2, H]
            valid = key_valid[:, step].reshape(b * n, e + 2)
            for block in self.blocks:
                x, weights = block(x, valid)
            # one split, not two slices (the same zero-filling in the backward)
            _, ent_t, h_t = torch.split(x, [1, e, 1], dim=1)
            h = h_t.squeeze(1)  # [B*N, H]
            hidden_out.append(h)
            entity_out.append(ent_t)  # [B*N, E, H]
            attention.append(weights[:, :, -1, 1:-1].detach())  # [B*N, heads, E] (replays)
        emb = torch.stack(hidden_out, 1).reshape(b, n, t, self.hidden).transpose(1, 2)
        ent_out = torch.stack(entity_out, 1).reshape(b, n, t, e, self.hidden).transpose(1, 2)
        attn = torch.stack(attention, 1).reshape(b, n, t, self.heads, e).transpose(1, 2)
        return AgentNetOutput(
            embedding=emb, hidden=h.reshape(b, n, self.hidden), entity_embedding=ent_out, attention=attn
        )
