"""The agent network's attention over packed keys as two compiled loops (forward and backward).

``EntityAttention.forward_packed`` attends one query per row over that row's present entity
slots (``packed_entities.py``). Written with torch ops, the softmax over each row's segment of
the packed keys is a dozen passes over [P, heads, head_dim] tensors (gathers of the queries,
products, a scatter max, exp, two index_adds, a division) and as many again in the backward
pass; on the CPU that was the largest part of the agent network's forward pass. The present
slots of a row are contiguous in the packed order (row-major), so one loop over the segments
computes, per row and head, the logits, the softmax and the weighted values in one pass, and
the backward pass is one more loop. Same formula, same numbers up to the order of float sums:

    logit_p = (q_row . k_p) / sqrt(head_dim)            over the row's valid (visible) keys p
    w_p     = exp(logit_p - max) / sum_valid exp(.)     0 on keys that are present but masked
    out_row = sum_p w_p v_p                             zeros for a row with no valid key

Backward, with g_p = dL/dw_p + dL/dout_row . v_p:  dL/dv_p = w_p dL/dout_row,
dL/dlogit_p = w_p (g_p - sum_p' w_p' g_p'), dL/dq_row = sum_p dL/dlogit_p k_p / sqrt(head_dim),
dL/dk_p = dL/dlogit_p q_row / sqrt(head_dim).

The loops run on CPU tensors; ``EntityAttention`` keeps its torch formulation for other devices.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit


@njit(cache=True)
def _segment_attention_forward(q, kv, row, valid, sqrt_dh, attended, weights, has_key):
    """q [R, h, dh], kv [P, 2, h, dh] (keys, values), row [P] (sorted), valid [P] bool ->
    attended [R, h, dh] (zeroed by the caller), weights [P, h], has_key [R] bool."""
    n_present = row.shape[0]
    heads, dh = q.shape[1], q.shape[2]
    start = 0
    while start < n_present:
        r = row[start]
        end = start
        while end < n_present and row[end] == r:
            end += 1
        for hh in range(heads):
            top = np.float32(-np.inf)
            for p in range(start, end):
                if valid[p]:
                    s = np.float32(0.0)
                    for d in range(dh):
                        s += kv[p, 0, hh, d] * q[r, hh, d]
                    s = s / sqrt_dh
                    weights[p, hh] = s
                    if s > top:
                        top = s
            total = np.float32(0.0)
            for p in range(start, end):
                if valid[p]:
                    e = np.float32(math.exp(weights[p, hh] - top))
                    weights[p, hh] = e
                    total += e
                else:
                    weights[p, hh] = 0.0
            if total > 0:
                has_key[r] = True
                for p in range(start, end):
                    w = weights[p, hh] / total
                    weights[p, hh] = w
                    if w != 0:
                        for d in range(dh):
                            attended[r, hh, d] += w * kv[p, 1, hh, d]
        start = end


@njit(cache=True)
def _segment_attention_backward(q, kv, row, valid, sqrt_dh, weights, g_attended, g_weights, g_q, g_kv):
    """The gradients of ``_segment_attention_forward``: g_attended [R, h, dh], g_weights [P, h]
    -> g_q [R, h, dh], g_kv [P, 2, h, dh] (both zeroed by the caller)."""
    n_present = row.shape[0]
    heads, dh = q.shape[1], q.shape[2]
    g_w = np.empty(n_present, np.float32)
    start = 0
    while start < n_present:
        r = row[start]
        end = start
        while end < n_present and row[end] == r:
            end += 1
        for hh in range(heads):
            dot = np.float32(0.0)
            for p in range(start, end):
                if valid[p]:
                    w = weights[p, hh]
                    g = g_weights[p, hh]
                    for d in range(dh):
                        g += g_attended[r, hh, d] * kv[p, 1, hh, d]
                        g_kv[p, 1, hh, d] = w * g_attended[r, hh, d]
                    g_w[p] = g
                    dot += w * g
            for p in range(start, end):
                if valid[p]:
                    g_logit = weights[p, hh] * (g_w[p] - dot) / sqrt_dh
                    for d in range(dh):
                        g_kv[p, 0, hh, d] = g_logit * q[r, hh, d]
                        g_q[r, hh, d] += g_logit * kv[p, 0, hh, d]
        start = end


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


class SegmentAttention(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q, kv, row, valid):
        rows, heads, dh = q.shape
        sqrt_dh = np.float32(math.sqrt(dh))
        q_np, kv_np = _np(q), _np(kv.view(-1, 2, heads, dh))
        row_np, valid_np = _np(row), _np(valid)
        attended = np.zeros((rows, heads, dh), np.float32)
        weights = np.empty((row_np.shape[0], heads), np.float32)
        has_key = np.zeros(rows, np.bool_)
        _segment_attention_forward(q_np, kv_np, row_np, valid_np, sqrt_dh, attended, weights, has_key)
        attended_t, weights_t, has_key_t = (torch.from_numpy(a) for a in (attended, weights, has_key))
        ctx.save_for_backward(q, kv, row, valid, weights_t)
        ctx.mark_non_differentiable(has_key_t)
        return attended_t, weights_t, has_key_t

    @staticmethod
    def backward(ctx, g_attended, g_weights, _g_has_key):
        q, kv, row, valid, weights = ctx.saved_tensors
        rows, heads, dh = q.shape
        g_q = np.zeros((rows, heads, dh), np.float32)
        g_kv = np.zeros((row.shape[0], 2, heads, dh), np.float32)
        g_att = np.zeros((rows, heads, dh), np.float32) if g_attended is None else _np(g_attended)
        g_w = np.zeros(tuple(weights.shape), np.float32) if g_weights is None else _np(g_weights)
        _segment_attention_backward(
            _np(q), _np(kv.view(-1, 2, heads, dh)), _np(row), _np(valid), np.float32(math.sqrt(dh)),
            weights.numpy(), g_att, g_w, g_q, g_kv,
        )  # fmt: skip
        return torch.from_numpy(g_q), torch.from_numpy(g_kv).view(kv.shape), None, None


def segment_attention(
    q: torch.Tensor, kv: torch.Tensor, row: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """q [R, h, dh] float32, kv [P, 2 * h * dh] (each present key's projected key, then value),
    row [P] int64 sorted (the row of each present key), valid [P] bool -> (attended [R, h, dh],
    weights [P, h], has_key [R] bool: the row has a valid key). CPU tensors only."""
    return SegmentAttention.apply(q, kv, row, valid)
