"""Parts of the motion optimisation's Adam step compiled with numba, each an `autograd.Function` with a hand-written
backward, for the CPU, where the same computation through autograd is many passes over a large tensor and
their per-operation overhead (docs/performance.md, "Throughput"):

- `jump_loss`: the (B, T − 1, K) vertex moves of a 341-vertex subset over 500 frames through autograd's norm,
  subtract, clamp, square and sum (and their backwards) cost 5.7 ms of a step, one loop each way 2.6 ms;
- `scene_terms`: penetration and support — the SDF's trilinear lookup and its gradient (`GridSampleSDF`'s
  values), the ground map (`GroundHeight`), both terms — in one pass (7.6 → ~3 ms on the active vertices);
- `smooth_in_time`: the residuals' Gaussian smoothing in time (2.5 → 0.9 ms).

Their autograd versions (`losses.jump_loss_reference`, `losses.penetration_loss` and `losses.support_loss`,
`motion.smooth_in_time`) are the references the tests compare against, and the path on other devices.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch
from torch import Tensor

from scenemotion.geometry.sdf_torch import GridSampleSDF
from scenemotion.geometry.trilinear import sdf_and_gradient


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


# ---- the scene terms: SDF, ground, penetration and support in one pass ---------------------------------------

@numba.njit(cache=True, error_model="numpy")
def _ground_at(heights, g_origin, cell, default_z, px, py):
    """`losses.GroundHeight` at one point: the nearest cell's height, `default_z` off the map."""
    i = int(np.floor((px - g_origin[0]) / cell + 0.5))
    j = int(np.floor((py - g_origin[1]) / cell + 0.5))
    if i < 0 or j < 0 or i >= heights.shape[0] or j >= heights.shape[1]:
        return default_z
    return heights[i, j]


@numba.njit(cache=True, error_model="numpy")
def _scene_terms(verts, tolerance, values, origin, voxel, heights, g_origin, cell, default_z, margin, softness,
                 pen, sup, g_verts, want_grad):
    """Per sequence the penetration and support terms (`losses.penetration_loss`, `losses.support_loss`) of
    `verts (B, T, M, 3)`, and with `want_grad` their per-vertex gradients `g_verts (2, B, T, M, 3)`."""
    n_seq, n_frames, n_vert = verts.shape[0], verts.shape[1], verts.shape[2]
    sdf = np.empty(n_vert)
    grad = np.empty((n_vert, 3))
    height = np.empty(n_vert)
    gap = np.empty(n_vert)
    gap_from_sdf = np.empty(n_vert, np.bool_)
    for b in range(n_seq):
        pen_total, sup_total = 0.0, 0.0
        for t in range(n_frames):
            frame_pen = 0.0
            lowest = np.inf
            for m in range(n_vert):
                px, py, pz = verts[b, t, m, 0], verts[b, t, m, 1], verts[b, t, m, 2]
                s, gx, gy, gz = sdf_and_gradient(values, origin, voxel, px, py, pz)
                h = pz - _ground_at(heights, g_origin, cell, default_z, px, py)
                sdf[m], height[m] = s, h
                grad[m, 0], grad[m, 1], grad[m, 2] = gx, gy, gz
                depth = max(-h, 0.0)
                scene = 0.0
                if h >= 0.0:
                    scene = max(-s - tolerance[b, t, m], 0.0)
                depth += scene
                frame_pen += depth * depth
                if want_grad:  # d (depth^2) / d vertex
                    w = 2.0 * depth
                    g_verts[0, b, t, m, 0] = 0.0
                    g_verts[0, b, t, m, 1] = 0.0
                    g_verts[0, b, t, m, 2] = 0.0
                    if h < 0.0:
                        g_verts[0, b, t, m, 2] = -w
                    elif scene > 0.0:
                        g_verts[0, b, t, m, 0] = -w * gx
                        g_verts[0, b, t, m, 1] = -w * gy
                        g_verts[0, b, t, m, 2] = -w * gz
                sc, hc = max(s, 0.0), max(h, 0.0)
                gap_from_sdf[m] = sc <= hc
                gap[m] = sc if sc <= hc else hc
                lowest = min(lowest, gap[m])
            pen_total += frame_pen
            # soft minimum of the gaps: -softness * log(sum exp(-gap / softness)), shifted by the minimum
            total = 0.0
            for m in range(n_vert):
                total += np.exp(-(gap[m] - lowest) / softness)
            nearest = lowest - softness * np.log(total)
            excess = max(nearest - margin, 0.0)
            sup_total += excess * excess
            if want_grad:
                for m in range(n_vert):
                    w = 2.0 * excess * np.exp(-(gap[m] - lowest) / softness) / total
                    g_verts[1, b, t, m, 0] = 0.0
                    g_verts[1, b, t, m, 1] = 0.0
                    g_verts[1, b, t, m, 2] = 0.0
                    if w == 0.0:
                        continue
                    if gap_from_sdf[m]:
                        if sdf[m] > 0.0:
                            g_verts[1, b, t, m, 0] = w * grad[m, 0]
                            g_verts[1, b, t, m, 1] = w * grad[m, 1]
                            g_verts[1, b, t, m, 2] = w * grad[m, 2]
                    elif height[m] > 0.0:
                        g_verts[1, b, t, m, 2] = w
        pen[b] = pen_total / n_frames
        sup[b] = sup_total / n_frames


class SceneTerms(torch.autograd.Function):
    """`(penetration (B,), support (B,))` of `losses.penetration_loss` and `losses.support_loss` for vertices
    `(B, T, M, 3)` against a `GridSampleSDF` and a `GroundHeight`, differentiable in the vertices."""

    @staticmethod
    def forward(ctx, verts: Tensor, tolerance: Tensor, sdf_arrays: tuple, ground_arrays: tuple, margin: float,
                softness: float):
        v = verts.detach().contiguous().numpy()
        tol = np.ascontiguousarray(np.broadcast_to(tolerance.detach().to(verts.dtype).numpy(), v.shape[:3]))
        n_seq = v.shape[0]
        pen, sup = np.empty(n_seq, v.dtype), np.empty(n_seq, v.dtype)
        want = verts.requires_grad
        g = np.empty((2, *v.shape), v.dtype) if want else np.empty((2, 1, 1, 1, 3), v.dtype)
        _scene_terms(v, tol, *sdf_arrays, *ground_arrays, margin, softness, pen, sup, g, want)
        ctx.grads = g
        return torch.from_numpy(pen), torch.from_numpy(sup)

    @staticmethod
    def backward(ctx, g_pen: Tensor | None, g_sup: Tensor | None):
        g = torch.from_numpy(ctx.grads)
        n_frames = g.shape[2]
        out = torch.zeros(g.shape[1:], dtype=g.dtype)
        for weights, part in ((g_pen, g[0]), (g_sup, g[1])):
            if weights is not None:
                out += part * (weights.to(g.dtype) / n_frames)[:, None, None, None]
        return out, None, None, None, None, None


def scene_arrays(sdf: Any, dtype: torch.dtype) -> tuple | None:
    """The numpy arrays `SceneTerms` reads of a `GridSampleSDF` (values (nx, ny, nz), origin, voxel), or None for
    another lookup."""
    if not isinstance(sdf, GridSampleSDF):
        return None
    return sdf.numpy_arrays(dtype)


def scene_terms(verts: Tensor, tolerance: Tensor, sdf_arrays: tuple, ground_arrays: tuple, margin: float,
                softness: float = 0.002) -> tuple[Tensor, Tensor]:
    """Penetration and support terms `(B,)` each, compiled (see `SceneTerms`)."""
    return SceneTerms.apply(verts, tolerance, sdf_arrays, ground_arrays, float(margin), float(softness))


# ---- the residuals' smoothing in time -------------------------------------------------------------------------

def smoothing_sources(n_frames: int, radius: int, segments=None) -> np.ndarray:
    """`(T, 2 r + 1)` the frame each tap of `motion.smooth_in_time` reads for each frame: frame t + k − r,
    clamped to the run `(start, end)` of `segments` that holds t (the whole motion when None)."""
    runs = [(0, n_frames)] if segments is None else list(segments)
    out = np.empty((n_frames, 2 * radius + 1), np.int64)
    taps = np.arange(-radius, radius + 1)
    for a, b in runs:
        t = np.arange(a, b)[:, None]
        out[a:b] = np.clip(t + taps[None], a, b - 1)
    return out


@numba.njit(cache=True)
def _smooth_forward(x, kernel, sources, out):
    n_seq, n_frames, n_ch = x.shape
    for b in range(n_seq):
        for t in range(n_frames):
            for c in range(n_ch):
                out[b, t, c] = 0.0
            for k in range(len(kernel)):
                w = kernel[k]
                s = sources[t, k]
                for c in range(n_ch):
                    out[b, t, c] += w * x[b, s, c]


@numba.njit(cache=True)
def _smooth_backward(g, kernel, sources, g_x):
    n_seq, n_frames, n_ch = g.shape
    g_x[:] = 0.0
    for b in range(n_seq):
        for t in range(n_frames):
            for k in range(len(kernel)):
                w = kernel[k]
                s = sources[t, k]
                for c in range(n_ch):
                    g_x[b, s, c] += w * g[b, t, c]


class SmoothInTime(torch.autograd.Function):
    """`motion.smooth_in_time` of `x (B, T, C)` with taps `kernel (2 r + 1,)` reading `sources` (from
    `smoothing_sources`), differentiable in `x`."""

    @staticmethod
    def forward(ctx, x: Tensor, kernel: np.ndarray, sources: np.ndarray) -> Tensor:
        xs = x.detach().contiguous().numpy()
        out = torch.empty(x.shape, dtype=x.dtype)
        _smooth_forward(xs, kernel.astype(xs.dtype), sources, out.numpy())
        ctx.saved = (kernel.astype(xs.dtype), sources, x.shape, x.dtype)
        return out

    @staticmethod
    def backward(ctx, g: Tensor):
        kernel, sources, shape, dtype = ctx.saved
        g_x = torch.empty(shape, dtype=dtype)
        _smooth_backward(g.to(dtype).contiguous().numpy(), kernel, sources, g_x.numpy())
        return g_x, None, None


def smooth_in_time(x: Tensor, kernel: np.ndarray, sources: np.ndarray) -> Tensor:
    """The residuals' smoothing in time, compiled (see `SmoothInTime`)."""
    return SmoothInTime.apply(x, kernel, sources)
