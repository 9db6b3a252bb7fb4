"""Rotation helpers and analytic two-bone leg IK for the procedural corpus (numpy, batched over frames)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def yaw_matrix(yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about +z by `yaw` radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(yaw.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def rotations_about_x(degrees: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about +x by `degrees` (T,): `axis_rotation("x", .)` for many angles at once."""
    a = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1], out[..., 1, 2], out[..., 2, 1], out[..., 2, 2] = c, -s, s, c
    return out


def heading_yaw(direction_xy: np.ndarray) -> np.ndarray:
    """Yaw (radians) that turns the rest body (facing −Y) to face `direction_xy` (..., 2)."""
    d = np.asarray(direction_xy, dtype=np.float64)
    return np.arctan2(d[..., 0], -d[..., 1])


def slerp_rotations(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-item slerp between rotation stacks a, b (N, 3, 3) at weights t (T,) -> (T, N, 3, 3)."""
    ra, rb = Rotation.from_matrix(a), Rotation.from_matrix(b)
    rel = (ra.inv() * rb).as_rotvec()  # (N, 3) shortest relative rotation
    t = np.asarray(t, dtype=np.float64)
    steps = Rotation.from_rotvec((t[:, None, None] * rel[None]).reshape(-1, 3)).as_matrix().reshape(len(t), -1, 3, 3)
    return np.einsum("nij,tnjk->tnik", a, steps)


def smoothstep(t: np.ndarray) -> np.ndarray:
    """Ease in and out on [0, 1] with zero velocity at both ends."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _frames(primary: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal frames (..., 3, 3) with columns [primary, lateral ⊥ primary, their cross]."""
    p = primary / np.linalg.norm(primary, axis=-1, keepdims=True)
    q = lateral - (lateral * p).sum(-1, keepdims=True) * p
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.stack([p, q, np.cross(p, q)], axis=-1)


def two_bone_ik(thigh: np.ndarray, shin: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hip and knee rotations that bring the ankle to `target` (T, 3), in the pelvis frame.

    `thigh` = rest knee − hip and `shin` = rest ankle − knee (3,). The knee bends about +x (forward
    knee) and the knee axis stays as close to the body's lateral axis as the target allows. Returns
    hip (T, 3, 3), knee (T, 3, 3) and the reach ratio |target| / leg length (T,) (> 1: clamped).
    """
    target = np.asarray(target, dtype=np.float64)
    dist = np.linalg.norm(target, axis=-1)
    leg = np.linalg.norm(thigh) + np.linalg.norm(shin)
    reach = dist / leg
    d = np.minimum(dist, 0.999 * leg)
    # |thigh + Rx(k) shin|^2 = |thigh|^2 + |shin|^2 + 2 (tx sx + |p||q| cos(k + delta))
    p, q = thigh[1:], shin[1:]
    delta = np.arctan2(q[1], q[0]) - np.arctan2(p[1], p[0])
    c = (d**2 - thigh @ thigh - shin @ shin - 2 * thigh[0] * shin[0]) / (2 * np.linalg.norm(p) * np.linalg.norm(q))
    k = np.arccos(np.clip(c, -1.0, 1.0)) - delta
    k = np.where(k < 0, k + 2 * np.pi, k)
    k = np.where(k > np.pi, 0.0, k)  # numerical guard: straight leg
    knee = rotations_about_x(np.rad2deg(np.atleast_1d(k)))
    limb = thigh[None] + np.einsum("tij,j->ti", knee, shin)
    lateral = np.broadcast_to(np.array([1.0, 0.0, 0.0]), limb.shape)
    hip = _frames(target, lateral) @ np.swapaxes(_frames(limb, lateral), -1, -2)
    return hip, knee, reach
