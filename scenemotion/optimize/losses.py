"""Loss terms of the motion optimisation after completion (supplement "Optimization", after Wang et al. 2021).

Pure functions of tensors, used by `scenemotion.optimize.motion`: feet on the ground and not sliding
while in stance, scene penetration, support, smoothness, jump (vertex moves per frame), fidelity to the
synthesized motion and to the anchors;
plus the ground height under a point they read (the fast differentiable SDF, `GridSampleSDF`, lives in
`geometry.sdf_torch` and is re-exported here).
Every term returns one unweighted value per sequence, `(B,)`, for inputs batched as `(B, T, ...)`;
a term with nothing to measure (no stance foot, fewer than 3 frames, no anchor) is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

import scenemotion.optimize.fused as fused
from scenemotion.geometry.floor import FloorMaps
from scenemotion.geometry.sdf_torch import GridSampleSDF, TorchSDF  # noqa: F401 - GridSampleSDF: re-exported


@dataclass(frozen=True)
class GroundHeight:
    """Ground height under world points: the floor maps' `ground_z (nx, ny)`, `default_z` where it has none.

    Nearest cell of the map (the same cells as `FloorMaps.cell_of`); points off the map or over a NaN
    cell get `default_z` (the room's floor level). The height is a constant of the optimisation: no
    gradient flows to the query points.
    """

    heights: Tensor  #: (nx, ny) metres, NaN already replaced by default_z
    origin_xy: Tensor  #: (2,) world x, y of cell (0, 0)
    cell_m: float
    default_z: float

    @classmethod
    def from_floor(cls, floor: FloorMaps, dtype: torch.dtype = torch.float32) -> "GroundHeight":
        """From a scene's `FloorMaps` (`PreprocessedScene.floor`): `ground_z`, NaN -> `floor_z`."""
        z = np.asarray(floor.ground_z, dtype=np.float64)
        z = np.where(np.isfinite(z), z, float(floor.floor_z))
        return cls(torch.as_tensor(z, dtype=dtype), torch.as_tensor(np.asarray(floor.origin_xy), dtype=dtype),
                   float(floor.cell_m), float(floor.floor_z))

    @classmethod
    def flat(cls, z: float, dtype: torch.dtype = torch.float32) -> "GroundHeight":
        """A flat floor at height `z` everywhere."""
        return cls(torch.full((1, 1), float(z), dtype=dtype), torch.zeros(2, dtype=dtype), 1.0, float(z))

    def numpy_arrays(self, dtype: torch.dtype) -> tuple:
        """`(heights, origin_xy, cell_m, default_z)` with the arrays as contiguous numpy of `dtype`, for compiled
        lookups (`optimize.fused`)."""
        return (np.ascontiguousarray(self.heights.detach().cpu().to(dtype).numpy()),
                np.ascontiguousarray(self.origin_xy.detach().cpu().to(dtype).numpy()), float(self.cell_m),
                float(self.default_z))

    def roughness_m(self) -> float:
        """The map's cell-to-cell noise: the robust standard deviation (1.4826 × median absolute value) of each
        height less the median of its 3 × 3 neighbourhood. 0 on a flat or stepped floor; on a scan, its sensor
        noise (~3 mm on `make-room --scan`'s 5 mm vertex noise), which no body can be held clear of."""
        from scipy import ndimage

        z = self.heights.detach().cpu().double().numpy()
        return float(1.4826 * np.median(np.abs(z - ndimage.median_filter(z, size=3, mode="nearest"))))

    def __call__(self, xy: Tensor) -> Tensor:
        """Ground height `(...)` under world points `xy (..., 2)`."""
        xy = xy.detach().to(self.heights.dtype)
        ij = torch.round((xy - self.origin_xy) / self.cell_m).long()
        nx, ny = self.heights.shape
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)
        i = ij[..., 0].clamp(0, nx - 1)
        j = ij[..., 1].clamp(0, ny - 1)
        return torch.where(inside, self.heights[i, j], torch.full_like(xy[..., 0], self.default_z))


def as_ground(ground: "GroundHeight | FloorMaps | float") -> GroundHeight:
    """A `GroundHeight` from a `FloorMaps`, a flat floor height (float) or a `GroundHeight` (returned as is)."""
    if isinstance(ground, GroundHeight):
        return ground
    if isinstance(ground, FloorMaps):
        return GroundHeight.from_floor(ground)
    return GroundHeight.flat(float(ground))


# ---- feet -------------------------------------------------------------------------------------

def foot_points(vertices: Tensor, left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
    """Per foot, the sole centroid and the lowest sole height, from posed vertices `(..., K, 3)`.

    `left`, `right`: indices into the K vertices of each foot's sole vertices. Returns
    `centroid (..., 2, 3)` (x, y, z means) and `lowest_z (..., 2)`, feet in the order left, right.
    The centroid moves with the foot as a whole; the lowest z is what rests on the ground.
    """
    both = vertices[..., torch.cat([left, right]), :]  # one gather: its backward fills one (..., K, 3) zero tensor
    feet = both.split([len(left), len(right)], dim=-2)
    centroid = torch.stack([f.mean(-2) for f in feet], -2)
    lowest = torch.stack([f[..., 2].amin(-1) for f in feet], -1)
    return centroid, lowest


def detect_stance(centroid: Tensor, lowest_z: Tensor, ground_z: Tensor, fps: float, speed_mps: float,
                  height_m: float) -> Tensor:
    """`(B, T, 2)` bool: a foot is in stance where it moves slower than `speed_mps` and its lowest
    sole point is at most `height_m` above the ground (below it counts as on it).

    `centroid (B, T, 2, 3)`, `lowest_z (B, T, 2)`, `ground_z (B, T, 2)`. Speed of the sole centroid
    (3-D) by central differences (one-sided at the ends); a single frame is in stance by height alone.
    """
    c = centroid.detach()
    if c.shape[1] >= 2:
        vel = torch.empty_like(c)
        vel[:, 1:-1] = 0.5 * (c[:, 2:] - c[:, :-2])
        vel[:, 0] = c[:, 1] - c[:, 0]
        vel[:, -1] = c[:, -1] - c[:, -2]
        slow = vel.norm(dim=-1) * fps < speed_mps
    else:
        slow = torch.ones(c.shape[:-1], dtype=torch.bool, device=c.device)
    low = (lowest_z.detach() - ground_z) <= height_m
    return slow & low


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """`(B,)` mean of `x (B, ...)` over the True entries of `mask` (same shape), 0 where none."""
    m = mask.to(x.dtype)
    dims = tuple(range(1, x.dim()))
    return (x * m).sum(dims) / m.sum(dims).clamp_min(1.0)


def foot_contact_loss(lowest_z: Tensor, ground_z: Tensor, stance: Tensor) -> Tensor:
    """`(B,)` mean squared gap (m²) between a stance foot's lowest sole point and the ground under it.

    `lowest_z`, `ground_z`, `stance`: `(B, T, 2)`. Pulls sunk feet up and hovering feet down.
    """
    return _masked_mean((lowest_z - ground_z) ** 2, stance)


def foot_skate_loss(centroid: Tensor, stance: Tensor, fps: float, contiguous: Tensor | None = None) -> Tensor:
    """`(B,)` mean squared horizontal speed ((m/s)²) of feet in stance at both ends of a step t -> t+1.

    `centroid (B, T, 2, 3)`, `stance (B, T, 2)`; `contiguous (T - 1,)` bool: which steps join consecutive frames
    of the motion (frames cut out by `optimize.windows` lie between the others; None: all).
    """
    if centroid.shape[1] < 2:
        return centroid.new_zeros(centroid.shape[0])
    speed2 = ((centroid[:, 1:, :, :2] - centroid[:, :-1, :, :2]) * fps).square().sum(-1)  # (B, T-1, 2)
    both = stance[:, 1:] & stance[:, :-1]
    if contiguous is not None:
        both = both & contiguous[None, :, None]
    return _masked_mean(speed2, both)


# ---- scene ------------------------------------------------------------------------------------

def penetration_depth(sdf: Tensor, height_m: Tensor, tolerance_m: Tensor | float = 0.0) -> Tensor:
    """Per-vertex penetration depth (m, >= 0) into the scene, `(..., K)`.

    `sdf (..., K)`: scene SDF at K body vertices (negative inside); `height_m (..., K)`: each vertex's
    height above the ground under it. Below the ground the depth is the height below it: the floor
    acts as a half-space, since the SDF of a floor slab turns back towards positive past half the
    slab's thickness (5 cm for a 10 cm slab) and would push a deeper vertex out through the bottom.
    Above the ground it is the SDF depth past `tolerance_m` (scalar or `(K,)`), which the optimiser
    gives the seat and back parts (`motion.penetration_tolerances`) so that a body resting on a
    cushion or a mattress is not pushed off it.
    """
    below = torch.relu(-height_m)
    scene = torch.where(height_m >= 0, torch.relu(-sdf - tolerance_m), torch.zeros_like(sdf))
    return below + scene


def penetration_loss(sdf: Tensor, height_m: Tensor, tolerance_m: Tensor | float = 0.0) -> Tensor:
    """`(B,)` per-frame sum over vertices of squared `penetration_depth` (m²), averaged over frames.

    `sdf`, `height_m`: `(B, T, K)`. A sum over vertices, not a mean: a few vertices deep in a table are
    not diluted by the hundreds that touch nothing.
    """
    return penetration_depth(sdf, height_m, tolerance_m).square().sum(-1).mean(-1)


def support_loss(sdf: Tensor, height_m: Tensor, margin_m: float = 0.02, softness_m: float = 0.002) -> Tensor:
    """`(B,)` mean over frames of the squared gap (m²) beyond `margin_m` between the body and whatever holds it:
    per frame the soft minimum (temperature `softness_m`) over vertices of their distance above a surface
    (`sdf` clamped at 0; the floor as a half-space through `height_m`), both `(B, T, K)`.

    A body is on something in every frame (a foot on the floor, buttocks on a seat, a back on a bed): a frame
    whose nearest vertex is more than a few centimetres from every surface is floating. The soft minimum puts
    the gradient on the few vertices closest to a surface, so the body is lowered onto it, not stretched; it
    reads up to `softness_m` × ln(vertices at the minimum) below the true minimum (a flat sole: ~1 cm), hence
    the small temperature.
    """
    gap = torch.minimum(sdf.clamp_min(0.0), height_m.clamp_min(0.0))
    nearest = -softness_m * torch.logsumexp(-gap / softness_m, dim=-1)
    return (nearest - margin_m).clamp_min(0.0).square().mean(-1)


# ---- motion -----------------------------------------------------------------------------------

def _second_difference(x: Tensor) -> Tensor:
    """`x[t+1] - 2 x[t] + x[t-1]` along dim 1 of `x (B, T, ...)`: `(B, T-2, ...)`."""
    return x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]


#: a joint's second difference more than this above its value in the input motion (metres per frame²,
#: 9 m/s² at 30 fps) counts as a spike the optimisation made
SPIKE_M = 0.01
SPIKE_WEIGHT = 1000.0


def joint_acceleration(joints: Tensor) -> Tensor:
    """`(B, T − 2, J)` norm of the second differences of joints `(B, T, J, 3)` (metres per frame²)."""
    return _second_difference(joints).norm(dim=-1)


def smoothness_loss(joints: Tensor, transl: Tensor, pose: Tensor, acc0: Tensor | None = None,
                    contiguous: Tensor | None = None) -> Tensor:
    """`(B,)` mean squared second differences (per frame², not per second²) of joints, pelvis and pose code,
    plus a spike term.

    `joints (B, T, J, 3)` and `transl (B, T, 3)` in metres (squared norm per joint, mean over joints and
    frames), `pose (B, T, D)` the 6D pose code (mean over entries and frames). A mean over joints and
    frames hardly sees one limb flipping in one frame, so the spike term adds, per frame, the squared
    excess of each joint's second difference over its input value `acc0 (B, T − 2, J)` (from
    `joint_acceleration` of the motion before optimisation; 0 if None) plus SPIKE_M, summed over joints.
    0 for fewer than 3 frames. `contiguous (T - 1,)` bool (as `foot_skate_loss`): only second differences over
    three consecutive frames of the motion count.
    """
    if joints.shape[1] < 3:
        return joints.new_zeros(joints.shape[0])
    if joints.device.type == "cpu" and joints.dtype in (torch.float32, torch.float64):  # one loop each way
        base = acc0 if acc0 is not None else joints.new_zeros(joints.shape[0], joints.shape[1] - 2, joints.shape[2])
        valid = (torch.ones(joints.shape[1] - 2, dtype=torch.bool) if contiguous is None
                 else contiguous[1:] & contiguous[:-1])
        return fused.smoothness_loss(joints, transl, pose, base, valid, SPIKE_M, SPIKE_WEIGHT)
    return smoothness_loss_reference(joints, transl, pose, acc0, contiguous)


def smoothness_loss_reference(joints: Tensor, transl: Tensor, pose: Tensor, acc0: Tensor | None = None,
                              contiguous: Tensor | None = None) -> Tensor:
    """`smoothness_loss` through autograd (any device; the compiled one's reference)."""
    if joints.shape[1] < 3:
        return joints.new_zeros(joints.shape[0])
    acc = _second_difference(joints)
    base = acc0 if acc0 is not None else torch.zeros_like(acc[..., 0])
    spike = (acc.norm(dim=-1) - base - SPIKE_M).clamp(min=0.0).square().sum(2)  # (B, T - 2)
    per_frame = (acc.square().sum(-1).mean(-1) + _second_difference(transl).square().sum(-1)
                 + _second_difference(pose).square().mean(-1) + SPIKE_WEIGHT * spike)
    if contiguous is None:
        return per_frame.mean(1)
    valid = (contiguous[1:] & contiguous[:-1]).to(per_frame.dtype)
    return (per_frame * valid).sum(1) / valid.sum().clamp_min(1.0)


def vertex_moves(vertices: Tensor) -> Tensor:
    """`(B, T − 1, K)` distance (m) each vertex of `vertices (B, T, K, 3)` moves from one frame to the next."""
    return (vertices[:, 1:] - vertices[:, :-1]).norm(dim=-1)


def jump_loss(vertices: Tensor, allowed_m: Tensor) -> Tensor:
    """`(B,)` per frame the squared excess (m²) of each vertex's move over `allowed_m (B, T − 1, K)`, summed over
    vertices, averaged over frames: no limb may be thrown out of the furniture in one frame. A sum over the
    vertices, as the penetration, so that a whole leg jumping costs more than the few vertices it frees."""
    if vertices.shape[1] < 2:
        return vertices.new_zeros(vertices.shape[0])
    if vertices.device.type == "cpu" and vertices.dtype in (torch.float32, torch.float64):
        return fused.jump_loss(vertices, allowed_m)  # the same term, one loop each way
    return jump_loss_reference(vertices, allowed_m)


def jump_loss_reference(vertices: Tensor, allowed_m: Tensor) -> Tensor:
    """`jump_loss` through autograd (any device; the compiled one's reference)."""
    return (vertex_moves(vertices) - allowed_m).clamp_min(0.0).square().sum(-1).mean(-1)


def trajectory_fidelity_loss(transl: Tensor, transl0: Tensor, global_orient: Tensor, global_orient0: Tensor) -> Tensor:
    """`(B,)` mean over frames of the squared pelvis offset (m²) plus the squared 6D root orientation change."""
    return (transl - transl0).square().sum(-1).mean(1) + (global_orient - global_orient0).square().sum(-1).mean(1)


def pose_fidelity_loss(pose: Tensor, pose0: Tensor) -> Tensor:
    """`(B,)` mean squared change of the 6D pose code `(B, T, D)` from the synthesized motion."""
    return (pose - pose0).square().mean((1, 2))


def anchor_loss(pose: Tensor, global_orient: Tensor, transl: Tensor, anchor_pose: Tensor, anchor_orient: Tensor,
                anchor_transl: Tensor, anchor_mask: Tensor) -> Tensor:
    """`(B,)` mean over anchor frames of the squared distance to the anchor: pelvis (m²), 6D root
    orientation and pose code (sums of squares over their entries).

    All `(B, T, ...)` with anchor values given per frame; `anchor_mask (B, T)` bool marks the anchor frames.
    """
    d = ((transl - anchor_transl).square().sum(-1) + (global_orient - anchor_orient).square().sum(-1)
         + (pose - anchor_pose).square().sum(-1))
    return _masked_mean(d, anchor_mask)
