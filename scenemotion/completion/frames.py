"""The local frame of one completion piece (stage 3): every network input and output lives in it.

Origin: the start pelvis x, y and the floor z; x axis: the start→end pelvis direction in the floor
plane (the start body's facing direction when start and end are closer than `MIN_MOVE_M`); z up.
Yaw follows the anchors' convention (`pose_code.yaw_rotmat`, a body at yaw 0 faces −Y, R = Rz(yaw) ·
R_canonical), so a body walking along local +x has local yaw `WALK_YAW_LOCAL` = π/2.
Every transform takes numpy arrays or torch tensors; a frame built by `stack_frames` (origin (B, 3),
heading (B,)) applies frame b to the b-th entry of the leading axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, TypeVar

import numpy as np
import torch

from scenemotion.errors import ConfigError

#: start and end pelvis closer than this (metres, in xy): the x axis is the start body's facing direction
MIN_MOVE_M = 0.1
#: local yaw of a body facing local +x (its front (sin yaw, −cos yaw) = (1, 0))
WALK_YAW_LOCAL = math.pi / 2

Array = TypeVar("Array", np.ndarray, torch.Tensor)


@dataclass(frozen=True, eq=False)
class LocalFrame:
    """Origin (3,) in world metres (start pelvis x, y; floor z) and heading (radians): the world angle of
    the local x axis, counter-clockwise from world +x. Batched: origin (B, 3) and heading (B,)."""

    origin: np.ndarray
    heading: float | np.ndarray

    @property
    def batched(self) -> bool:
        return np.ndim(self.origin) == 2

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError("an unbatched LocalFrame has no length")
        return int(np.shape(self.origin)[0])

    def __getitem__(self, b: int) -> "LocalFrame":
        """Frame b of a batched frame."""
        return LocalFrame(np.asarray(self.origin)[b].copy(), float(np.asarray(self.heading)[b]))


def stack_frames(frames: Sequence[LocalFrame]) -> LocalFrame:
    """One batched frame (origin (B, 3), heading (B,)) from B unbatched ones."""
    return LocalFrame(np.stack([np.asarray(f.origin, np.float64) for f in frames]),
                      np.array([float(f.heading) for f in frames]))


def direction_to_yaw(angle: Array | float) -> Array | float:
    """Yaw of a body facing along the floor direction `angle` (radians from +x): angle + π/2."""
    return angle + math.pi / 2


def yaw_to_direction(yaw: Array | float) -> Array | float:
    """Floor direction (radians from +x) a body with this yaw faces: yaw − π/2."""
    return yaw - math.pi / 2


def wrap_angle(a: Array) -> Array:
    """Angles wrapped to (−π, π]."""
    if torch.is_tensor(a):
        return torch.atan2(torch.sin(a), torch.cos(a))
    return np.arctan2(np.sin(a), np.cos(a))


def local_frame(start_transl: np.ndarray, end_transl: np.ndarray, start_yaw: float, floor_z: float) -> LocalFrame:
    """The frame of a piece from pelvis `start_transl` (3,) to `end_transl` (3,) (world metres).

    `start_yaw` (radians, anchors' convention) sets the x axis when the ends are closer than MIN_MOVE_M.
    """
    s = np.asarray(start_transl, np.float64).reshape(-1)
    e = np.asarray(end_transl, np.float64).reshape(-1)
    if s.shape != (3,) or e.shape != (3,) or not (np.isfinite(s).all() and np.isfinite(e).all()):
        raise ConfigError(f"local_frame: start_transl {s.tolist()} and end_transl {e.tolist()} must be finite (3,) "
                          "pelvis positions in metres")
    d = e[:2] - s[:2]
    if np.hypot(*d) >= MIN_MOVE_M:
        heading = math.atan2(d[1], d[0])
    else:
        heading = float(yaw_to_direction(float(start_yaw)))
    heading = math.atan2(math.sin(heading), math.cos(heading))
    return LocalFrame(np.array([s[0], s[1], float(floor_z)]), heading)


# ---- transforms ------------------------------------------------------------------------------------------


def _params(frame: LocalFrame, x: Array) -> tuple[Array, Array, Array]:
    """(origin, cos h, sin h): origin broadcasts against x (..., 3), cos/sin against x[..., 0]."""
    origin = np.asarray(frame.origin, np.float64)
    heading = np.asarray(frame.heading, np.float64)
    if frame.batched:
        b = origin.shape[0]
        if x.shape[0] != b:
            raise ConfigError(f"a batched LocalFrame of {b} frames needs inputs with leading axis {b}, "
                              f"got shape {tuple(x.shape)}")
        origin = origin.reshape((b,) + (1,) * (x.ndim - 2) + (3,))
        heading = heading.reshape((b,) + (1,) * (x.ndim - 2))
    if torch.is_tensor(x):
        o = torch.as_tensor(origin, dtype=x.dtype, device=x.device)
        h = torch.as_tensor(heading, dtype=x.dtype, device=x.device)
        return o, torch.cos(h), torch.sin(h)
    return origin, np.cos(heading), np.sin(heading)


def _rotate_xy(v: Array, c: Array, s: Array) -> Array:
    """Rotate the first two components of v (..., 3) by the angle whose cos/sin are c, s (broadcast to v[..., 0])."""
    x, y = v[..., 0], v[..., 1]
    nx, ny = c * x - s * y, s * x + c * y
    if torch.is_tensor(v):
        return torch.stack([nx, ny, v[..., 2]], -1)
    return np.stack([nx, ny, v[..., 2]], -1)


def points_to_local(frame: LocalFrame, xyz: Array) -> Array:
    """World points (..., 3) -> local: Rz(−heading) · (p − origin)."""
    o, c, s = _params(frame, xyz)
    return _rotate_xy(xyz - o, c, -s)


def points_to_world(frame: LocalFrame, xyz: Array) -> Array:
    """Local points (..., 3) -> world: Rz(heading) · p + origin."""
    o, c, s = _params(frame, xyz)
    return _rotate_xy(xyz, c, s) + o


def _heading(frame: LocalFrame, yaw: Array) -> Array:
    h = np.asarray(frame.heading, np.float64)
    if frame.batched:
        h = h.reshape((h.shape[0],) + (1,) * (yaw.ndim - 1))
    if torch.is_tensor(yaw):
        return torch.as_tensor(h, dtype=yaw.dtype, device=yaw.device)
    return h


def yaw_to_local(frame: LocalFrame, yaw: Array) -> Array:
    """World yaw (...,) radians -> local yaw, wrapped to (−π, π]."""
    return wrap_angle(yaw - _heading(frame, yaw))


def yaw_to_world(frame: LocalFrame, yaw: Array) -> Array:
    """Local yaw (...,) radians -> world yaw, wrapped to (−π, π]."""
    return wrap_angle(yaw + _heading(frame, yaw))


def _rotate_6d(frame: LocalFrame, orient6d: Array, sign: float) -> Array:
    _, c, s = _params(frame, orient6d)
    a = _rotate_xy(orient6d[..., 0:3], c, sign * s)
    b = _rotate_xy(orient6d[..., 3:6], c, sign * s)
    return torch.cat([a, b], -1) if torch.is_tensor(orient6d) else np.concatenate([a, b], -1)


def orient_to_local(frame: LocalFrame, orient6d: Array) -> Array:
    """World 6D orientation (..., 6) -> local: the 6D of Rz(−heading) · R (both columns rotated)."""
    return _rotate_6d(frame, orient6d, -1.0)


def orient_to_world(frame: LocalFrame, orient6d: Array) -> Array:
    """Local 6D orientation (..., 6) -> world: the 6D of Rz(heading) · R."""
    return _rotate_6d(frame, orient6d, 1.0)


# ---- planned-path encodings ----------------------------------------------------------------------------


def straight_planned(end_xy: np.ndarray, frames: int, start_yaw: float, end_yaw: float) -> np.ndarray:
    """(M, 4) local planned path x, y, cos φ, sin φ: the straight line from (0, 0) to `end_xy` (2,) in
    `frames` uniform steps, φ = its walking yaw; when the ends are closer than MIN_MOVE_M, φ turns
    linearly along the shorter arc from `start_yaw` to `end_yaw` (local radians). Training uses this
    (supplement: "the directions pointing from the beginning to the ending point")."""
    end_xy = np.asarray(end_xy, np.float64).reshape(2)
    u = np.linspace(0.0, 1.0, frames)
    xy = u[:, None] * end_xy[None]
    if np.hypot(*end_xy) >= MIN_MOVE_M:
        phi = np.full(frames, float(direction_to_yaw(math.atan2(end_xy[1], end_xy[0]))))
    else:
        delta = math.atan2(math.sin(end_yaw - start_yaw), math.cos(end_yaw - start_yaw))
        phi = start_yaw + u * delta
    return np.column_stack([xy, np.cos(phi), np.sin(phi)]).astype(np.float32)


def resample_planned(frame: LocalFrame, xy: np.ndarray, yaw: np.ndarray, frames: int) -> np.ndarray:
    """(M, 4) local x, y, cos φ, sin φ of a world polyline `xy` (P, 2) with yaws `yaw` (P,), resampled to
    `frames` points uniform in arc length (yaw interpolated on its unwrapped angle). A polyline of one
    point, or of zero length, repeats it."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    yaw = np.unwrap(np.asarray(yaw, np.float64).reshape(-1))
    if len(xy) != len(yaw) or len(xy) == 0:
        raise ConfigError(f"resample_planned: xy {xy.shape} and yaw {yaw.shape} must have the same P >= 1 samples")
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 1e-9:
        q_xy = np.repeat(xy[:1], frames, 0)
        q_yaw = np.repeat(yaw[:1], frames)
    else:
        t = np.linspace(0.0, s[-1], frames)
        q_xy = np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])
        q_yaw = np.interp(t, s, yaw)
    z = np.full((frames, 1), float(np.asarray(frame.origin)[2]))
    loc = points_to_local(frame, np.concatenate([q_xy, z], 1))
    phi = yaw_to_local(frame, q_yaw)
    return np.column_stack([loc[:, :2], np.cos(phi), np.sin(phi)]).astype(np.float32)


__all__ = [
    "MIN_MOVE_M", "WALK_YAW_LOCAL", "LocalFrame", "stack_frames", "local_frame", "points_to_local", "points_to_world",
    "yaw_to_local", "yaw_to_world", "orient_to_local", "orient_to_world", "direction_to_yaw", "yaw_to_direction",
    "wrap_angle", "straight_planned", "resample_planned",
]
