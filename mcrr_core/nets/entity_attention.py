"""Lean masked multi-head attention: one query per row over a set of keys.

Used wherever a fixed-size vector must be read out of a variable-size entity set (the agent
network's relation representation, the mixer's per-agent read-out of the state entities).
It is a plain re-implementation rather than ``nn.MultiheadAttention`` because that module is
slow on CPU for many tiny attention problems (one query, ~10 keys) and needs reshaping to
(seq, batch, dim). Here the key and value projections are folded into the query side (see
``forward``), so the per-entity work is two small batched products over the raw keys.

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
from typing import TYPE_CHECKING

import torch
from torch import nn

from mcrr_core.nets.segment_attention import segment_attention

if TYPE_CHECKING:
    from mcrr_core.nets.packed_entities import PackedEntities


class EntityAttention(nn.Module):
    """Scaled dot-product multi-head attention with one query per row and a key mask.

    Args:
        query_dim: width of the query input.
        key_dim: width of the key/value input.
        embed_dim: total attention width (split over ``heads``; must be divisible).
        heads: number of heads.
        out_dim: width of the output projection (defaults to ``embed_dim``).
    """

    def __init__(self, query_dim: int, key_dim: int, embed_dim: int, heads: int, out_dim: int | None = None):
        super().__init__()
        if embed_dim % heads != 0:
            raise ValueError(f"embed_dim={embed_dim} not divisible by heads={heads}")
        self.heads = heads
        self.head_dim = embed_dim // heads
        self.q_proj = nn.Linear(query_dim, embed_dim)
        self.kv_proj = nn.Linear(key_dim, 2 * embed_dim)  # keys and values in one GEMM
        self.out_proj = nn.Linear(embed_dim, out_dim if out_dim is not None else embed_dim)

    def forward(self, query: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lead = query.shape[:-1]
        n_keys, key_dim = keys.shape[-2:]
        h, dh = self.heads, self.head_dim
        rows = query[..., 0].numel()
        # Keys and values are never projected per entity: with W_k, W_v the per-head slices of
        # kv_proj, q_h . (W_k x + b_k) = (W_k^T q_h) . x + q_h . b_k, and
        # sum_j w_j (W_v x_j + b_v) = W_v (sum_j w_j x_j) + b_v sum_j w_j. Both sides are exact;
        # the right ones cost h * key_dim per entity instead of 2 * embed * key_dim and never
        # build the [..., K, 2 * embed] tensor (with its backward), which dominated the update.
        w_k, w_v = self.kv_proj.weight.view(2, h, dh, key_dim).unbind(0)  # [h, dh, key_dim]
        b_k, b_v = self.kv_proj.bias.view(2, h, dh).unbind(0)  # [h, dh]
        q = self.q_proj(query).reshape(rows, h, dh)  # [R, h, dh]
        q_fold = torch.bmm(q.transpose(0, 1), w_k).transpose(0, 1)  # [R, h, key_dim]
        x = keys.reshape(rows, n_keys, key_dim)  # [R, K, key_dim]
        logits = torch.bmm(x, q_fold.transpose(1, 2))  # [R, K, h]
        logits = (logits + (q * b_k).sum(-1).unsqueeze(1)) / math.sqrt(dh)
        key_mask = mask.reshape(rows, n_keys, 1)  # [R, K, 1]
        # Masked keys get the most negative finite value (not -inf): exp(min - max) underflows
        # to exactly 0 when the row has a valid key, and a row with no valid key gives a finite
        # uniform softmax that the multiplication by the mask below turns into zeros. No NaN in
        # the forward or the backward pass.
        logits = logits.masked_fill(~key_mask, torch.finfo(logits.dtype).min)
        weights = (torch.softmax(logits, dim=1) * key_mask).transpose(1, 2)  # [R, h, K]

        pooled = torch.bmm(weights, x)  # [R, h, key_dim]
        attended = torch.bmm(pooled.transpose(0, 1), w_v.transpose(1, 2)).transpose(0, 1)
        attended = attended + b_v * weights.sum(-1, keepdim=True)  # [R, h, dh]
        out = self.out_proj(attended.reshape(*lead, h * dh))  # [..., out_dim]
        any_valid = mask.any(dim=-1, keepdim=True)  # [..., 1]
        out = out * any_valid  # zero rows w/o keys
        return out, weights.reshape(*lead, h, n_keys)  # [..., h, K]

    def forward_packed(
        self, query: torch.Tensor, keys: PackedEntities, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` with the keys given packed (``packed_entities.py``): the same outputs, and
        work in proportion to the present keys. query [..., query_dim], keys: the [..., K,
        key_dim] set packed, mask [..., K] bool (True only on present keys)."""
        lead = query.shape[:-1]
        n_keys = mask.shape[-1]
        h, dh = self.heads, self.head_dim
        rows = query[..., 0].numel()
        q = self.q_proj(query).reshape(rows, h, dh)  # [R, h, dh]
        # Projected per present key (one GEMM over P rows) instead of folded into the queries:
        # the two are the same numbers, and with few keys per row the GEMM is the cheaper.
        kv = self.kv_proj(keys.values)  # [P, 2 * h * dh]: keys, then values
        valid = mask.reshape(-1).index_select(0, keys.index)  # [P]
        if kv.device.type == "cpu" and kv.dtype == torch.float32:
            # the softmax over each row's keys as one compiled loop (segment_attention.py)
            attended, w, has_key = segment_attention(q, kv, keys.row, valid)
            out = self.out_proj(attended.reshape(*lead, h * dh)) * has_key.reshape(*lead, 1)  # [..., out_dim]
            weights = w.new_zeros(rows * n_keys, h).index_copy(0, keys.index, w)  # [R*K, h]
            return out, weights.view(*lead, n_keys, h).transpose(-1, -2)  # [..., h, K]
        k, v = kv.view(-1, 2, h, dh).unbind(1)  # [P, h, dh] each
        logit = (k * q.index_select(0, keys.row)).sum(-1) / math.sqrt(dh)  # [P, h]
        # The softmax over each row's valid keys, on the packed keys: exp(l - max) / sum. The
        # max only shifts the exponents (the softmax does not depend on it), so it carries no
        # gradient; masked keys weigh exactly 0; a row with no valid key gets weights 0.
        valid = valid.unsqueeze(-1)  # [P, 1]
        logit = logit.masked_fill(~valid, torch.finfo(logit.dtype).min)
        with torch.no_grad():
            row_max = logit.new_full((rows, h), torch.finfo(logit.dtype).min).scatter_reduce_(
                0, keys.row.unsqueeze(-1).expand(-1, h), logit, "amax"
            )  # [R, h]
        e = torch.exp(logit - row_max.index_select(0, keys.row)) * valid  # [P, h]
        total = e.new_zeros(rows, h).index_add(0, keys.row, e)  # [R, h]
        w = e / total.clamp_min(torch.finfo(e.dtype).tiny).index_select(0, keys.row)  # [P, h]
        attended = q.new_zeros(rows, h, dh).index_add(0, keys.row, w.unsqueeze(-1) * v)  # [R, h, dh]
        out = self.out_proj(attended.reshape(*lead, h * dh))  # [..., out_dim]
        out = out * (total[:, :1] > 0).reshape(*lead, 1)  # zero rows w/o keys
        weights = w.new_zeros(rows * n_keys, h).index_copy(0, keys.index, w)  # [R*K, h]
        return out, weights.view(*lead, n_keys, h).transpose(-1, -2)  # [..., h, K]
