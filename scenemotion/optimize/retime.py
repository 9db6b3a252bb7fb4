"""No vertex faster than `max_move_m` a frame: the final motion slowed down where it is faster.

Stage 3 completes every piece in the same M frames, so a long piece walks fast, and the planted gait swings
a foot at about three times the pelvis's speed (0.1 m a frame at 30 fps from a 0.8 m/s walk); getting onto
a seat or a bed the legs swing faster still. Limiting each frame's move in the optimiser costs the feet their
footprints, so the motion is retimed instead: where the fastest vertex moves more than `max_move_m` between
two frames, that stretch gets proportionally more frames (the factor widened and smoothed over about a
second, so the body slows down and speeds up rather than stutters), and every frame is re-sampled from the
motion by linear interpolation (6D rotations re-orthonormalised). Each stretch between two anchor frames
is retimed on its own with a whole number of frames, so every anchor stays an exact frame of the motion.
Nothing changes where the motion is slow enough.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy import ndimage

from scenemotion.body.base import BodyModel
from scenemotion.body.pose_code import rotmat_to_6d, sixd_to_rotmat

#: frames over which a slow-down is widened and smoothed (σ of the Gaussian; its window is 4σ wide)
SLOWDOWN_SIGMA_FRAMES = 6.0
#: rounds of retiming: interpolation is not exactly linear motion, so a frame can stay a little fast
RETIME_ROUNDS = 3


@torch.no_grad()
def frame_moves(body: BodyModel, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """`(T − 1,)` the largest distance any body vertex moves between consecutive frames (m)."""
    as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=body.dtype)  # noqa: E731
    v = body(as_t(pose), as_t(global_orient), as_t(transl)).vertices
    if len(v) < 2:
        return np.zeros(0)
    return (v[1:] - v[:-1]).norm(dim=-1).amax(-1).double().numpy()


def slowdown(moves: np.ndarray, max_move_m: float, sigma: float = SLOWDOWN_SIGMA_FRAMES) -> np.ndarray:
    """`(T − 1,)` how many times longer each frame interval must last: 1 where `moves` are within
    `max_move_m`, at least moves / max_move_m elsewhere, widened over ±2σ frames and smoothed over ±2σ more
    (nothing changes 4σ away from a frame that is too fast)."""
    need = np.maximum(np.asarray(moves, np.float64) / max_move_m, 1.0)
    if not (need > 1.0).any():
        return need
    spread = ndimage.gaussian_filter1d(ndimage.maximum_filter1d(need, int(4 * sigma) + 1, mode="nearest"), sigma,
                                       mode="nearest", truncate=2.0)
    return np.maximum(need, spread)


def warp_times(factor: np.ndarray, boundaries: np.ndarray) -> np.ndarray:
    """`(T',)` the input time (fractional frame) of every output frame: each stretch between consecutive
    `boundaries` (sorted frames, first 0 and last T − 1) lasts ceil(sum of its `factor`) frames, spent in
    proportion to `factor` (the rounding added where it is above 1); intervals of factor 1 keep their
    frames."""
    out = [np.zeros(1)]
    for a, b in zip(boundaries[:-1], boundaries[1:]):
        k = factor[a:b]
        if not (k > 1.0).any():
            out.append(np.arange(a + 1, b + 1, dtype=np.float64))
            continue
        n = int(np.ceil(k.sum() - 1e-9))
        # output time at each input frame; the rounding goes to the slowed intervals, so the others stay
        # one frame long and their frames whole frames of the input
        extra = k - 1.0
        clock = np.concatenate([[0.0], np.cumsum(1.0 + extra * ((n - len(k)) / extra.sum()))])
        out.append(np.interp(np.arange(1, n + 1, dtype=np.float64), clock, np.arange(a, b + 1, dtype=np.float64)))
    return np.concatenate(out)


def resample(x: np.ndarray, times: np.ndarray, rotations_6d: bool = False) -> np.ndarray:
    """`x (T, ...)` at fractional frames `times (T',)`: linear between neighbours; 6D rotation codes
    (..., 6k) re-orthonormalised when `rotations_6d`."""
    x = np.asarray(x)
    lo = np.clip(np.floor(times).astype(np.int64), 0, len(x) - 1)
    hi = np.minimum(lo + 1, len(x) - 1)
    w = (times - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    out = (1.0 - w) * x[lo].astype(np.float64) + w * x[hi].astype(np.float64)
    if rotations_6d:
        shape = out.shape
        out = rotmat_to_6d(sixd_to_rotmat(torch.as_tensor(out.reshape(-1, 6)))).numpy().reshape(shape)
    exact = w.reshape(-1) == 0.0  # whole frames are copied, not re-orthonormalised
    out[exact] = x[lo[exact]]
    return out.astype(x.dtype)


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Input times of a motion retimed twice: `inner` frames of the first retiming at `outer` times."""
    return resample(inner, outer)


def nearest_frames(times: np.ndarray, n_frames: int) -> np.ndarray:
    """The input frame nearest to each output time: per-frame labels and flags of a retimed motion."""
    return np.clip(np.rint(times).astype(np.int64), 0, n_frames - 1)


def map_frames(frames: Any, times: np.ndarray) -> np.ndarray:
    """The output frame of each input frame in `frames`: the first output frame at or after it."""
    f = np.asarray(frames, np.float64).reshape(-1)
    return np.searchsorted(times, f - 1e-9).clip(0, len(times) - 1).astype(np.int64)


def retime(body: BodyModel, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray, anchor_frames: Any,
           max_move_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """`(pose, global_orient, transl, times)`: the motion retimed so that no vertex moves more than
    `max_move_m` between frames, and the input time of each output frame; `times` is None (and the
    motion returned as it is) where it already was that slow, or when `max_move_m` <= 0."""
    n = len(transl)
    if max_move_m <= 0 or n < 2:
        return pose, global_orient, transl, None
    frames = np.asarray(anchor_frames, np.int64).reshape(-1)
    boundaries = np.unique(np.concatenate([[0, n - 1], frames[(frames >= 0) & (frames < n)]]))
    times, p, o, t = None, pose, global_orient, transl
    for _ in range(RETIME_ROUNDS):
        moves = frame_moves(body, p, o, t)
        if moves.max() <= max_move_m:
            break
        at = map_frames(boundaries, times) if times is not None else boundaries
        step = warp_times(slowdown(moves, max_move_m), at)
        times = step if times is None else compose(step, times)
        p, o, t = (resample(x, times, rot) for x, rot in ((pose, True), (global_orient, True), (transl, False)))
    return p, o, t, times
