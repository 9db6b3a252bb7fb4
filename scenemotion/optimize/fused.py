"""Parts of the motion optimisation's Adam step compiled with numba, each an `autograd.Function` with a hand-written
backward, for the CPU, where the same computation through autograd is many passes over a large tensor and
their per-operation overhead (docs/performance.md, "Throughput"):

- `jump_loss`: the (B, T − 1, K) vertex moves of a 341-vertex subset over 500 frames through autograd's norm,
  subtract, clamp, square and sum (and their backwards) cost 5.7 ms of a step, one loop each way 2.6 ms;
- `scene_terms`: penetration and support — the SDF's trilinear lookup and its gradient (`GridSampleSDF`'s
  values), the ground map (`GroundHeight`), both terms — in one pass (7.6 → ~3 ms on the active vertices);
- `smooth_in_time`: the residuals' Gaussian smoothing in time (2.5 → 0.9 ms);
- `smoothness_loss`: the second differences of joints, pelvis and pose code and the spike term (3.5 → 1.5 ms at
  313 frames).

Their autograd versions (`losses.jump_loss_reference`, `losses.penetration_loss` and `losses.support_loss`,
`motion.smooth_in_time`, `losses.smoothness_loss_reference`) are the references the tests compare against, and the
path on other devices.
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
                sq, a = dx * dx + dy * dy + dz * dz, allowed[b, t, k]
                if sq > a * a:  # past the allowance (most moves are not: no square root for them)
                    e = max(np.sqrt(sq) - a, 0.0)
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
                sq, a = dx * dx + dy * dy + dz * dz, allowed[b, t, k]
                if not sq > a * a:  # not past the allowance: no gradient
                    continue
                d = np.sqrt(sq)
                w = scale * max(d - a, 0.0) / max(d, 1e-30)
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


# ---- the smoothness term -------------------------------------------------------------------------------------

@numba.njit(cache=True, error_model="numpy")
def _smooth_loss_forward(joints, transl, pose, base, valid, denom, spike_m, spike_weight, out):
    """`out (B,)`: `losses.smoothness_loss` — per frame triple the mean squared second difference of the joints, that
    of the pelvis, the mean one of the pose code and the spike term, averaged over the `valid (T - 2,)` triples."""
    n_seq, n_frames, n_joint = joints.shape[0], joints.shape[1], joints.shape[2]
    n_code = pose.shape[2]
    for b in range(n_seq):
        total = 0.0
        for m in range(n_frames - 2):
            if valid[m] == 0.0:
                continue
            acc, spike = 0.0, 0.0
            for j in range(n_joint):
                sq = 0.0
                for c in range(3):
                    a = joints[b, m + 2, j, c] - 2.0 * joints[b, m + 1, j, c] + joints[b, m, j, c]
                    sq += a * a
                acc += sq
                e = max(np.sqrt(sq) - base[b, m, j] - spike_m, 0.0)
                spike += e * e
            root = 0.0
            for c in range(3):
                a = transl[b, m + 2, c] - 2.0 * transl[b, m + 1, c] + transl[b, m, c]
                root += a * a
            code = 0.0
            for d in range(n_code):
                a = pose[b, m + 2, d] - 2.0 * pose[b, m + 1, d] + pose[b, m, d]
                code += a * a
            total += valid[m] * (acc / n_joint + root + code / n_code + spike_weight * spike)
        out[b] = total / denom


@numba.njit(cache=True, error_model="numpy")
def _smooth_loss_backward(joints, transl, pose, base, valid, denom, spike_m, spike_weight, g_out, g_joints,
                          g_transl, g_pose):
    """The gradients of joints, pelvis and pose code from that of `_smooth_loss_forward`'s output: each second
    difference's gradient goes to its three frames with weights 1, −2, 1."""
    n_seq, n_frames, n_joint = joints.shape[0], joints.shape[1], joints.shape[2]
    n_code = pose.shape[2]
    g_joints[:] = 0.0
    g_transl[:] = 0.0
    g_pose[:] = 0.0
    for b in range(n_seq):
        for m in range(n_frames - 2):
            scale = g_out[b] * valid[m] / denom
            if scale == 0.0:
                continue
            for j in range(n_joint):
                a0 = joints[b, m + 2, j, 0] - 2.0 * joints[b, m + 1, j, 0] + joints[b, m, j, 0]
                a1 = joints[b, m + 2, j, 1] - 2.0 * joints[b, m + 1, j, 1] + joints[b, m, j, 1]
                a2 = joints[b, m + 2, j, 2] - 2.0 * joints[b, m + 1, j, 2] + joints[b, m, j, 2]
                norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
                e = max(norm - base[b, m, j] - spike_m, 0.0)
                w = scale * (2.0 / n_joint + (spike_weight * 2.0 * e / norm if e > 0.0 else 0.0))
                for c, a in ((0, a0), (1, a1), (2, a2)):
                    g = w * a
                    g_joints[b, m + 2, j, c] += g
                    g_joints[b, m + 1, j, c] -= 2.0 * g
                    g_joints[b, m, j, c] += g
            for c in range(3):
                g = scale * 2.0 * (transl[b, m + 2, c] - 2.0 * transl[b, m + 1, c] + transl[b, m, c])
                g_transl[b, m + 2, c] += g
                g_transl[b, m + 1, c] -= 2.0 * g
                g_transl[b, m, c] += g
            for d in range(n_code):
                g = scale * 2.0 / n_code * (pose[b, m + 2, d] - 2.0 * pose[b, m + 1, d] + pose[b, m, d])
                g_pose[b, m + 2, d] += g
                g_pose[b, m + 1, d] -= 2.0 * g
                g_pose[b, m, d] += g


class SmoothnessLoss(torch.autograd.Function):
    """`losses.smoothness_loss` of `joints (B, T, J, 3)`, `transl (B, T, 3)`, `pose (B, T, D)` (T >= 3), with the
    input's joint accelerations `base (B, T − 2, J)` and the frame triples that count `valid (T − 2,)` (float 0/1)
    as constants, differentiable in the first three."""

    @staticmethod
    def forward(ctx, joints: Tensor, transl: Tensor, pose: Tensor, base: Tensor, valid: Tensor, spike_m: float,
                spike_weight: float):
        arrays = tuple(x.detach().to(joints.dtype).contiguous().numpy() for x in (joints, transl, pose, base))
        valid_np = valid.detach().to(torch.float64).contiguous().numpy()
        denom = max(float(valid_np.sum()), 1.0)
        out = torch.empty(joints.shape[0], dtype=joints.dtype)
        _smooth_loss_forward(*arrays, valid_np, denom, spike_m, spike_weight, out.numpy())
        ctx.saved = (arrays, valid_np, denom, spike_m, spike_weight)
        return out

    @staticmethod
    def backward(ctx, g_out: Tensor):
        arrays, valid, denom, spike_m, spike_weight = ctx.saved
        grads = tuple(torch.empty(x.shape, dtype=torch.from_numpy(x).dtype) for x in arrays[:3])
        _smooth_loss_backward(*arrays, valid, denom, spike_m, spike_weight,
                              g_out.to(torch.float64).contiguous().numpy(), *(g.numpy() for g in grads))
        return (*grads, None, None, None, None)


def smoothness_loss(joints: Tensor, transl: Tensor, pose: Tensor, base: Tensor, valid: Tensor, spike_m: float,
                    spike_weight: float) -> Tensor:
    """`(B,)` the smoothness term (`losses.smoothness_loss`), compiled (see `SmoothnessLoss`)."""
    return SmoothnessLoss.apply(joints, transl, pose, base, valid, float(spike_m), float(spike_weight))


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
def _scene_terms(verts, active, tolerance, values, origin, voxel, heights, g_origin, cell, default_z, margin,
                 softness, pen, sup, g_verts, want_grad):
    """Per sequence the penetration and support terms (`losses.penetration_loss`, `losses.support_loss`) of the
    vertices `active (B, T, M)` (indices into K; empty: all K) of `verts (B, T, K, 3)`, whose tolerances are
    `tolerance (K,)`, and with `want_grad` their gradients `g_verts (2, B, T, M, 3)`, per active vertex."""
    n_seq, n_frames = verts.shape[0], verts.shape[1]
    use_active = active.size > 0
    n_vert = active.shape[2] if use_active else verts.shape[2]
    sdf = np.empty(n_vert)
    grad = np.empty((n_vert, 3))
    height = np.empty(n_vert)
    gap = np.empty(n_vert)
    gap_from_sdf = np.empty(n_vert, np.bool_)
    weight = np.empty(n_vert)
    for b in range(n_seq):
        pen_total, sup_total = 0.0, 0.0
        for t in range(n_frames):
            frame_pen = 0.0
            lowest = np.inf
            for m in range(n_vert):
                k = active[b, t, m] if use_active else m
                px, py, pz = verts[b, t, k, 0], verts[b, t, k, 1], verts[b, t, k, 2]
                s, gx, gy, gz = sdf_and_gradient(values, origin, voxel, px, py, pz)
                h = pz - _ground_at(heights, g_origin, cell, default_z, px, py)
                sdf[m], height[m] = s, h
                grad[m, 0], grad[m, 1], grad[m, 2] = gx, gy, gz
                depth = max(-h, 0.0)
                scene = 0.0
                if h >= 0.0:
                    scene = max(-s - tolerance[k], 0.0)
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
                weight[m] = np.exp(-(gap[m] - lowest) / softness)
                total += weight[m]
            nearest = lowest - softness * np.log(total)
            excess = max(nearest - margin, 0.0)
            sup_total += excess * excess
            if want_grad:
                for m in range(n_vert):
                    w = 2.0 * excess * weight[m] / total  # 0 for the whole frame when it is held (most are)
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


@numba.njit(cache=True, error_model="numpy")
def _vertex_grads(g, active, w_pen, w_sup, out):
    """`out (B, T, K, 3)`: the active vertices' gradients `g (2, B, T, M, 3)` weighted per sequence by `w_pen`,
    `w_sup (B,)` and added at their vertex `active (B, T, M)` (empty: vertex m); 0 at the others."""
    out[:] = 0.0
    use_active = active.size > 0
    for b in range(g.shape[1]):
        for t in range(g.shape[2]):
            for m in range(g.shape[3]):
                k = active[b, t, m] if use_active else m
                for c in range(3):
                    out[b, t, k, c] += w_pen[b] * g[0, b, t, m, c] + w_sup[b] * g[1, b, t, m, c]


class SceneTerms(torch.autograd.Function):
    """`(penetration (B,), support (B,))` of `losses.penetration_loss` and `losses.support_loss` for the vertices
    `active (B, T, M)` (indices into K, or None: all) of `verts (B, T, K, 3)`, whose penetration tolerances are
    `tolerance (K,)`, against a `GridSampleSDF` and a `GroundHeight`; differentiable in `verts`. Reading the active
    vertices here, not from a gathered copy, spares the gather and its backward's scatter into a zeroed copy of
    every vertex."""

    @staticmethod
    def forward(ctx, verts: Tensor, tolerance: Tensor, active: Tensor | None, sdf_arrays: tuple, ground_arrays: tuple,
                margin: float, softness: float):
        v = verts.detach().contiguous().numpy()
        tol = np.ascontiguousarray(np.broadcast_to(tolerance.detach().to(verts.dtype).numpy(), v.shape[2:3]))
        idx = (active.detach().to(torch.int64).contiguous().numpy() if active is not None
               else np.zeros((0, 0, 0), np.int64))
        n_seq, n_act = v.shape[0], idx.shape[2] if active is not None else v.shape[2]
        pen, sup = np.empty(n_seq, v.dtype), np.empty(n_seq, v.dtype)
        want = verts.requires_grad
        g = np.empty((2, n_seq, v.shape[1], n_act, 3), v.dtype) if want else np.empty((2, 1, 1, 1, 3), v.dtype)
        _scene_terms(v, idx, tol, *sdf_arrays, *ground_arrays, margin, softness, pen, sup, g, want)
        ctx.saved = (g, idx, v.shape)
        return torch.from_numpy(pen), torch.from_numpy(sup)

    @staticmethod
    def backward(ctx, g_pen: Tensor | None, g_sup: Tensor | None):
        g, idx, shape = ctx.saved
        n_frames = shape[1]
        weights = [np.zeros(shape[0]) if w is None else (w.detach().to(torch.float64) / n_frames).numpy()
                   for w in (g_pen, g_sup)]
        out = np.empty(shape, g.dtype)
        _vertex_grads(g, idx, weights[0], weights[1], out)
        return torch.from_numpy(out), None, None, None, None, None, None


def scene_arrays(sdf: Any, dtype: torch.dtype) -> tuple | None:
    """The numpy arrays `SceneTerms` reads of a `GridSampleSDF` (values (nx, ny, nz), origin, voxel), or None for
    another lookup."""
    if not isinstance(sdf, GridSampleSDF):
        return None
    return sdf.numpy_arrays(dtype)


def scene_terms(verts: Tensor, tolerance: Tensor, sdf_arrays: tuple, ground_arrays: tuple, margin: float,
                softness: float = 0.002, active: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Penetration and support terms `(B,)` each, compiled (see `SceneTerms`)."""
    return SceneTerms.apply(verts, tolerance, active, sdf_arrays, ground_arrays, float(margin), float(softness))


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
