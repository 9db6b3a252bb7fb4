"""Loss terms of the motion optimisation compiled with a hand-written backward, for the CPU, where the same term
through autograd is many passes over a large tensor.

`jump_loss`: the (B, T − 1, K) vertex moves of a 341-vertex subset over 500 frames through autograd's norm,
subtract, clamp, square and sum (and their backwards) cost 6.6 ms of a 33 ms Adam step; one loop over the
moves each way costs a fraction of it. `losses.jump_loss` is the reference the tests compare against.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor


@numba.njit(cache=True, error_model="numpy")
def _jump_forward(v, allowed, out):
    """`out (B,)`: per sequence the mean over frames of the summed squared excess of each vertex's move."""
    n_seq, n_frames, n_vert = v.shape[0], v.shape[1], v.shape[2]
    for b in range(n_seq):
        total = 0.0
        for t in range(n_frames - 1):
            for k in range(n_vert):
                dx = v[b, t + 1, k, 0] - v[b, t, k, 0]
                dy = v[b, t + 1, k, 1] - v[b, t, k, 1]
                dz = v[b, t + 1, k, 2] - v[b, t, k, 2]
                e = max(np.sqrt(dx * dx + dy * dy + dz * dz) - allowed[b, t, k], 0.0)
                total += e * e
        out[b] = total / (n_frames - 1)


@numba.njit(cache=True, error_model="numpy")
def _jump_backward(v, allowed, g_out, g_v):
    """`g_v (B, T, K, 3)`: the gradient of the vertices from that of `_jump_forward`'s output."""
    n_seq, n_frames, n_vert = v.shape[0], v.shape[1], v.shape[2]
    g_v[:] = 0.0
    for b in range(n_seq):
        scale = 2.0 * g_out[b] / (n_frames - 1)
        for t in range(n_frames - 1):
            for k in range(n_vert):
                dx = v[b, t + 1, k, 0] - v[b, t, k, 0]
                dy = v[b, t + 1, k, 1] - v[b, t, k, 1]
                dz = v[b, t + 1, k, 2] - v[b, t, k, 2]
                d = np.sqrt(dx * dx + dy * dy + dz * dz)
                w = scale * max(d - allowed[b, t, k], 0.0) / max(d, 1e-30)  # 0 unless past the allowance
                g_v[b, t + 1, k, 0] += w * dx
                g_v[b, t + 1, k, 1] += w * dy
                g_v[b, t + 1, k, 2] += w * dz
                g_v[b, t, k, 0] -= w * dx
                g_v[b, t, k, 1] -= w * dy
                g_v[b, t, k, 2] -= w * dz


class JumpLoss(torch.autograd.Function):
    """`losses.jump_loss` of `vertices (B, T, K, 3)` (T >= 2) and `allowed_m (B, T − 1, K)`, differentiable in the
    vertices (the allowance is a constant of the optimisation)."""

    @staticmethod
    def forward(ctx, vertices: Tensor, allowed_m: Tensor) -> Tensor:
        v = vertices.detach().contiguous().numpy()
        allowed = allowed_m.detach().to(vertices.dtype).contiguous().numpy()
        out = torch.empty(v.shape[0], dtype=vertices.dtype)
        _jump_forward(v, allowed, out.numpy())
        ctx.saved = (v, allowed)
        return out

    @staticmethod
    def backward(ctx, g_out: Tensor):
        v, allowed = ctx.saved
        g_v = torch.empty(v.shape, dtype=torch.from_numpy(v).dtype)
        _jump_backward(v, allowed, g_out.to(g_v.dtype).contiguous().numpy(), g_v.numpy())
        return g_v, None


def jump_loss(vertices: Tensor, allowed_m: Tensor) -> Tensor:
    """`(B,)` the jump term (`losses.jump_loss`), compiled; the vertices need at least 2 frames."""
    return JumpLoss.apply(vertices, allowed_m)
