"""Lean masked multi-head attention: one query per row over a set of keys.

Used wherever a fixed-size vector must be read out of a variable-size entity set (the agent
network's relation representation, the mixer's per-agent read-out of the state entities).
It is a plain re-implementation rather than ``nn.MultiheadAttention`` because that module is
slow on CPU for many tiny attention problems (one query, ~10 keys) and needs reshaping to
(seq, batch, dim). Here the projections are three big GEMMs and the attention itself two
broadcast products over arbitrary leading dimensions.

Shapes (``...`` is any number of leading dims, e.g. [B, T, N]):
    query [..., query_dim]          one query per row
    keys  [..., K, key_dim]         the set; keys double as values
    mask  [..., K] bool             True = attend to this key
returns
    out     [..., out_dim]          zeros on rows with no valid key
    weights [..., heads, K]         softmax over valid keys (sums to 1), exactly 0 on masked
                                    keys, all zeros on rows with no valid key
"""
from __future__ import annotations

import math

import torch
from torch import nn


class EntityAttention(nn.Module):
    """Scaled dot-product multi-head attention with one query per row and a key mask.

    Args:
        query_dim: width of the query input.
        key_dim: width of the key/value input.
        embed_dim: total attention width (split over ``heads``; must be divisible).
        heads: number of heads.
        out_dim: width of the output projection (defaults to ``embed_dim``).
    """

    def __init__(self, query_dim: int, key_dim: int, embed_dim: int, heads: int,
                 out_dim: int | None = None):
        super().__init__()
        if embed_dim % heads != 0:
            raise ValueError(f"embed_dim={embed_dim} not divisible by heads={heads}")
        self.heads = heads
        self.head_dim = embed_dim // heads
        self.q_proj = nn.Linear(query_dim, embed_dim)
        self.kv_proj = nn.Linear(key_dim, 2 * embed_dim)   # keys and values in one GEMM
        self.out_proj = nn.Linear(embed_dim, out_dim if out_dim is not None else embed_dim)

    def forward(self, query: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        lead = query.shape[:-1]
        n_keys = keys.shape[-2]
        h, dh = self.heads, self.head_dim
        q = self.q_proj(query).view(*lead, h, dh)             # [..., h, dh]
        kv = self.kv_proj(keys).view(*lead, n_keys, 2, h, dh)
        k, v = kv[..., 0, :, :], kv[..., 1, :, :]               # [..., K, h, dh] each

        # Broadcast-multiply-and-sum instead of einsum/bmm: for one query and ~10 keys per row
        # the batched tiny matmuls (plus their layout copies) are ~3x slower on CPU.
        logits = (k * q.unsqueeze(-3)).sum(-1) / math.sqrt(dh)               # [..., K, h]
        key_mask = mask.unsqueeze(-1)                                        # [..., K, 1]
        # Masked keys get the most negative finite value (not -inf): exp(min - max) underflows
        # to exactly 0 when the row has a valid key, and a row with no valid key gives a finite
        # uniform softmax that the multiplication by the mask below turns into zeros. No NaN in
        # the forward or the backward pass.
        logits = logits.masked_fill(~key_mask, torch.finfo(logits.dtype).min)
        weights = torch.softmax(logits, dim=-2) * key_mask                   # [..., K, h]

        attended = (weights.unsqueeze(-1) * v).sum(-3)                       # [..., h, dh]
        out = self.out_proj(attended.reshape(*lead, h * dh))                # [..., out_dim]
        any_valid = mask.any(dim=-1, keepdim=True)                          # [..., 1]
        out = out * any_valid                                               # zero rows w/o keys
        return out, weights.transpose(-1, -2)                                # [..., h, K]
