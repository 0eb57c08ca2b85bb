"""A one-layer ``nn.GRU`` over whole sequences with a hand-written backward pass.

The forward pass is the module's own (ATen's fused loop, run without recording a graph). On
the CPU, autograd's backward through that loop replays every time step as a dozen small nodes,
and it was a fifth of a TD update. Here the backward recomputes the gates for all steps at once
from the saved outputs (two GEMMs), so the sequential part is one small GEMM and three
elementwise ops per step; the weight gradients are one GEMM each over all steps.

PyTorch's GRU (gates in the order r, z, n of ``weight_ih_l0`` / ``weight_hh_l0``):

    r = sigmoid(x W_ir^T + b_ir + h W_hr^T + b_hr)
    z = sigmoid(x W_iz^T + b_iz + h W_hz^T + b_hz)
    n = tanh(x W_in^T + b_in + r * (h W_hn^T + b_hn))
    h' = (1 - z) * n + z * h

With g = dL/dh' (from the output and from the next step), every gate gradient is g times a
factor known once the gates are: d(r pre) = g (1 - z)(1 - n^2) (h W_hn^T + b_hn) r (1 - r),
d(z pre) = g (h - n) z (1 - z), d(n pre) = g (1 - z)(1 - n^2), and the hidden-side n gradient
is d(n pre) r. So dL/dh = g z + [the hidden-side gate gradients] W_hh is all the loop computes.
"""

from __future__ import annotations

import torch
from torch import nn


class _GRUSequence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, h0, w_ih, w_hh, b_ih, b_hh, gru: nn.GRU):
        out, h_last = gru(x, h0.unsqueeze(0))  # [N, T, H], [1, N, H]
        ctx.save_for_backward(x, h0, out, w_ih, w_hh, b_ih, b_hh)
        return out, h_last

    @staticmethod
    def backward(ctx, g_out, g_last):
        x, h0, out, w_ih, w_hh, b_ih, b_hh = ctx.saved_tensors
        n_seq, steps, hidden = out.shape
        # time-major, so that each step is one contiguous slice
        x_t = x.transpose(0, 1)  # [T, N, I]
        h_prev = torch.cat([h0.unsqueeze(0), out.transpose(0, 1)[:-1]])  # [T, N, H]
        gi = torch.addmm(b_ih, x_t.reshape(-1, x.shape[-1]), w_ih.t()).view(steps, n_seq, 3, hidden)
        gh = torch.addmm(b_hh, h_prev.reshape(-1, hidden), w_hh.t()).view(steps, n_seq, 3, hidden)
        r = torch.sigmoid(gi[:, :, 0] + gh[:, :, 0])
        z = torch.sigmoid(gi[:, :, 1] + gh[:, :, 1])
        n = torch.tanh(gi[:, :, 2] + r * gh[:, :, 2])
        d_n = (1 - z) * (1 - n * n)  # d(n pre) / g
        d_r = d_n * gh[:, :, 2] * r * (1 - r)  # d(r pre) / g
        d_z = (h_prev - n) * z * (1 - z)  # d(z pre) / g
        hidden_factor = torch.stack([d_r, d_z, d_n * r], dim=2)  # [T, N, 3, H]: hidden-side gates / g
        g_steps = g_out.transpose(0, 1) if g_out is not None else out.new_zeros(steps, n_seq, hidden)
        g = torch.empty(steps, n_seq, hidden, dtype=out.dtype, device=out.device)  # dL/dh' per step
        carry = g_last.squeeze(0) if g_last is not None else out.new_zeros(n_seq, hidden)
        for t in range(steps - 1, -1, -1):
            g_t = torch.add(g_steps[t], carry, out=g[t])
            d_gates = (g_t.unsqueeze(1) * hidden_factor[t]).view(n_seq, 3 * hidden)
            carry = torch.addcmul(d_gates @ w_hh, g_t, z[t])
        d_gh = (g.unsqueeze(2) * hidden_factor).view(-1, 3 * hidden)  # [T*N, 3H]
        d_gi = (g.unsqueeze(2) * torch.stack([d_r, d_z, d_n], dim=2)).view(-1, 3 * hidden)
        grad_x = (d_gi @ w_ih).view(steps, n_seq, -1).transpose(0, 1)
        return (
            grad_x,
            carry,
            d_gi.t() @ x_t.reshape(-1, x.shape[-1]),
            d_gh.t() @ h_prev.reshape(-1, hidden),
            d_gi.sum(0),
            d_gh.sum(0),
            None,
        )


def gru_sequence(gru: nn.GRU, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``gru(x, h0)`` for a one-layer, batch-first, unidirectional GRU with biases: x [N, T, I],
    h0 [N, H] or None -> (outputs [N, T, H], last state [1, N, H]); the same numbers, and under
    autograd the backward pass above."""
    if h0 is None:
        h0 = x.new_zeros(x.shape[0], gru.hidden_size)
    params = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    if not torch.is_grad_enabled() or not (x.requires_grad or h0.requires_grad or any(p.requires_grad for p in params)):
        return gru(x, h0.unsqueeze(0))
    return _GRUSequence.apply(x, h0, *params, gru)
