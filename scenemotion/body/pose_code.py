"""The pose code every network shares, and the 6D / yaw / axis-angle rotation helpers around it.

Pose code (`pose`, shape `(B, D)`, `D = 6 * (n_bones - 1)`): for every bone of the rig except the
root, in the rig's bone order (`BodyModel.bone_names`), the bone's rotation relative to its parent
as a 6D vector (Zhou et al. 2019). Rotations are expressed in world-aligned axes of the rest pose
(z up, front −Y; as SMPL does), so a rotation about +x bends a knee or a hip the same way on every
body model. The zero rotation (identity code, `[1, 0, 0, 0, 1, 0]` per bone) is the rest pose.

6D layout: the first two *columns* of the rotation matrix, `[R00, R10, R20, R01, R11, R21]`;
decoding orthonormalises them by Gram–Schmidt and takes the third column as their cross product.
"""

from __future__ import annotations

import torch
from torch import Tensor

#: the 6D code of the identity rotation
IDENTITY_6D: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)

_EPS = 1e-8


def rotmat_to_6d(rotmat: Tensor) -> Tensor:
    """`(..., 3, 3)` rotation matrices -> `(..., 6)`: first column, then second column."""
    return torch.cat([rotmat[..., :, 0], rotmat[..., :, 1]], dim=-1)


def sixd_to_rotmat(sixd: Tensor) -> Tensor:
    """`(..., 6)` -> `(..., 3, 3)` rotation matrices by Gram–Schmidt (any non-degenerate input)."""
    a1, a2 = sixd[..., 0:3], sixd[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def encode(rotmats: Tensor) -> Tensor:
    """Per-bone local rotations `(B, N, 3, 3)` -> pose code `(B, 6 N)` (bone order kept)."""
    if rotmats.shape[-2:] != (3, 3) or rotmats.dim() != 4:
        raise ValueError(f"encode expects (B, N, 3, 3) rotation matrices, got {tuple(rotmats.shape)}")
    return rotmat_to_6d(rotmats).reshape(rotmats.shape[0], -1)


def decode(code: Tensor) -> Tensor:
    """Pose code `(B, 6 N)` -> per-bone local rotations `(B, N, 3, 3)`."""
    if code.dim() != 2 or code.shape[1] % 6:
        raise ValueError(f"decode expects a (B, 6 N) pose code, got {tuple(code.shape)}")
    return sixd_to_rotmat(code.reshape(code.shape[0], -1, 6))


def identity_code(batch: int, n_bones: int, *, dtype: torch.dtype = torch.float32,
                  device: torch.device | str = "cpu") -> Tensor:
    """`(batch, 6 n_bones)` code of the rest pose (every bone at the identity rotation)."""
    one = torch.tensor(IDENTITY_6D, dtype=dtype, device=device)
    return one.repeat(batch, n_bones)


def identity_6d(batch: int, *, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> Tensor:
    """`(batch, 6)` global orientation of an upright body facing −Y."""
    return identity_code(batch, 1, dtype=dtype, device=device)


def yaw_rotmat(yaw: Tensor | float) -> Tensor:
    """Rotation by `yaw` radians about +z (counter-clockwise seen from above): `(...,)` -> `(..., 3, 3)`."""
    yaw = yaw if torch.is_tensor(yaw) else torch.tensor(yaw, dtype=torch.get_default_dtype())
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


def yaw_6d(yaw: Tensor | float) -> Tensor:
    """Global orientation `(..., 6)` of an upright body turned by `yaw` about +z (yaw 0 faces −Y)."""
    return rotmat_to_6d(yaw_rotmat(yaw))


def rotmat_to_yaw(rotmat: Tensor) -> Tensor:
    """Heading `(...,)` in radians of `(..., 3, 3)` orientations: the angle of the body's left axis (+x at rest).

    Exact inverse of `yaw_rotmat`; for a tilted body (lying, bending) it is the yaw of the rotated
    x axis projected on the floor, which stays defined when the body lies on its back or front.
    """
    return torch.atan2(rotmat[..., 1, 0], rotmat[..., 0, 0])


def split_heading(global_orient: Tensor) -> tuple[Tensor, Tensor]:
    """(yaw (B,), heading-free orientation 6D (B, 6)) with R = Rz(yaw) · R_canonical."""
    r = sixd_to_rotmat(global_orient)
    yaw = rotmat_to_yaw(r)
    return yaw, rotmat_to_6d(yaw_rotmat(-yaw).to(r.dtype) @ r)


def with_heading(canonical: Tensor, yaw: Tensor) -> Tensor:
    """6D orientation Rz(yaw) · R_canonical, (B, 6)."""
    return rotmat_to_6d(yaw_rotmat(yaw).to(canonical.dtype) @ sixd_to_rotmat(canonical))


def facing_direction(rotmat: Tensor) -> Tensor:
    """Unit vector `(..., 3)` the body faces for a global orientation (−Y at rest)."""
    return -rotmat[..., :, 1]


def axis_angle_to_rotmat(axis_angle: Tensor) -> Tensor:
    """Rodrigues: `(..., 3)` rotation vectors (radians) -> `(..., 3, 3)`; smooth at zero."""
    angle2 = (axis_angle * axis_angle).sum(-1, keepdim=True)
    angle = torch.sqrt(angle2.clamp_min(1e-12))
    small = angle2 < 1e-8
    # sin(x)/x and (1 - cos x)/x^2 with their Taylor expansions near zero
    a = torch.where(small, 1 - angle2 / 6, torch.sin(angle) / angle)
    b = torch.where(small, 0.5 - angle2 / 24, (1 - torch.cos(angle)) / angle2.clamp_min(1e-12))
    x, y, z = axis_angle.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
                     torch.stack([-y, x, zero], -1)], -2)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand(k.shape)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def rotmat_to_quat(rotmat: Tensor) -> Tensor:
    """`(..., 3, 3)` -> unit quaternions `(..., 4)` as (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m = rotmat
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    candidates = torch.stack([
        torch.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                     m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                     m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                     m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                     1 - m00 - m11 + m22], -1),
    ], -2)  # (..., 4, 4): row i is 4 q_i q
    best = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
                       -1).argmax(-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.where(q[..., :1] < 0, -q, q)


def rotmat_to_axis_angle(rotmat: Tensor) -> Tensor:
    """`(..., 3, 3)` -> rotation vectors `(..., 3)` with angle in [0, π] (robust near 0 and π)."""
    q = rotmat_to_quat(rotmat)
    w, xyz = q[..., :1], q[..., 1:]
    s = xyz.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, w)
    scale = torch.where(s < 1e-6, 2 / w.clamp_min(_EPS), angle / s.clamp_min(1e-12))
    return xyz * scale


def random_rotmat(shape: tuple[int, ...], *, generator: torch.Generator | None = None, seed: int | None = None,
                  dtype: torch.dtype = torch.float32) -> Tensor:
    """Rotations drawn uniformly (normalised Gaussian quaternions): `shape + (3, 3)`.

    Give `seed` or a `torch.Generator`; the same seed gives the same rotations.
    """
    if generator is None:
        if seed is None:
            raise ValueError("random_rotmat needs a seed or a torch.Generator")
        generator = torch.Generator().manual_seed(seed)
    q = torch.randn(*shape, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    r = torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    return r.to(dtype)


def geodesic_angle(r1: Tensor, r2: Tensor) -> Tensor:
    """Angle in radians `(...,)` of the rotation taking `r1` to `r2` (both `(..., 3, 3)`)."""
    cos = (((r1.transpose(-1, -2) @ r2).diagonal(dim1=-2, dim2=-1).sum(-1)) - 1) / 2
    return torch.arccos(cos.clamp(-1.0, 1.0))


__all__ = [
    "IDENTITY_6D", "rotmat_to_6d", "sixd_to_rotmat", "encode", "decode", "identity_code", "identity_6d",
    "yaw_rotmat", "yaw_6d", "rotmat_to_yaw", "facing_direction", "axis_angle_to_rotmat",
    "rotmat_to_axis_angle", "rotmat_to_quat", "random_rotmat", "geodesic_angle",
]
