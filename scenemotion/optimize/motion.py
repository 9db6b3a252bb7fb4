"""Motion optimisation after completion (supplement "Optimization"; objectives of Wang et al. 2021):
Adam on per-frame residuals of pose code, 6D root orientation and pelvis position of the whole sequence.

Last stage before export. Terms (`scenemotion.optimize.losses`): stance feet on the ground and not
sliding, scene penetration (TorchSDF) of a vertex subset, support, smoothness, jump (no vertex thrown in
one frame), fidelity to the synthesized trajectory and pose, and the interaction anchors kept at their
frames. Also the metrics the tests and the populate report use (`foot_skate_m`, `penetration_stats`), computed without gradients.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor

import scenemotion.body.pose_code as pose_code
import scenemotion.optimize.fused as fused
import scenemotion.optimize.losses as losses
from scenemotion.body.base import BodyModel
from scenemotion.config import DEFAULT_MOTION_OPTIM, MotionOptimConfig
from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.geometry.floor import FloorMaps
from scenemotion.geometry.sdf import trilinear
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.optimize.footplant import anchor_pin, plant_feet
from scenemotion.optimize.losses import GridSampleSDF, GroundHeight, as_ground
from scenemotion.optimize.retime import retime
from scenemotion.optimize.windows import FrameWindows

#: the loss terms, in the order of `MotionOptimResult.losses_before` (plus "total", the weighted sum)
TERMS: tuple[str, ...] = ("foot_contact", "foot_skate", "penetration", "support", "smooth", "jump", "fidelity",
                          "pose_fidelity", "anchor")
#: the body parts that rest on seats, beds and backrests, penetrated up to the config's tolerance
RESTING_PARTS: tuple[str, ...] = ("buttocks", "back")
#: a stance foot further than this from the ground under it needs the optimisation (`MotionObjective.needs_work`)
WINDOW_FOOT_GAP_M = 0.002
#: ... as does one sliding faster than this (the planted feet of the gait table are slower than 0.05 m/s)
WINDOW_SKATE_MPS = 0.02
#: ... and a frame whose nearest vertex is further than this from every surface (half the support margin: the
#: optimisation's neighbours brought frames 2.1-2.7 cm up in the air within 2 cm when they were left out)
WINDOW_GAP_M = 0.01
#: on a noisy floor (a scan) the depth and foot thresholds are at least this many times its roughness
#: (`GroundHeight.roughness_m`): millimetres into sensor noise give the steps nothing real to do
WINDOW_NOISE_ALLOWANCE = 2.0

Ground = GroundHeight | FloorMaps | float


@dataclass(frozen=True)
class MotionOptimResult:
    """The optimised motion as float32 CPU tensors, shaped as the input: `(T, ...)` or `(B, T, ...)`.

    `pose (…, T, D)` and `global_orient (…, T, 6)` are re-orthonormalised 6D codes, `transl (…, T, 3)`
    the pelvis in metres; `stance (…, T, 2)` the stance feet (left, right) detected before optimising.
    Losses are unweighted per term plus "total" (the weighted sum), each averaged over the B sequences.
    """

    pose: Tensor
    global_orient: Tensor
    transl: Tensor
    stance: Tensor
    losses_before: dict[str, float]
    losses_after: dict[str, float]
    seconds: float
    iterations: int


# ---- inputs -----------------------------------------------------------------------------------

def _batched(x: Any, name: str, width: int, dtype: torch.dtype) -> Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x.detach()).to("cpu", dtype)
    if t.dim() not in (2, 3) or t.shape[-1] != width:
        raise BodyInputError(f"{name} must be (T, {width}) or (B, T, {width}), got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise BodyInputError(f"{name} holds NaN or infinite values; fix the motion before optimising it")
    return t if t.dim() == 3 else t[None]


def _inputs(body: BodyModel, pose: Any, global_orient: Any, transl: Any) -> tuple[Tensor, Tensor, Tensor, bool]:
    """`(B, T, ...)` float tensors and whether the input had no batch axis."""
    single = np.ndim(pose) == 2
    p = _batched(pose, "pose", body.pose_dim, body.dtype)
    o = _batched(global_orient, "global_orient", 6, body.dtype)
    t = _batched(transl, "transl", 3, body.dtype)
    if not (p.shape[:2] == o.shape[:2] == t.shape[:2]) or p.shape[1] == 0:
        raise BodyInputError(f"pose {tuple(p.shape)}, global_orient {tuple(o.shape)} and transl {tuple(t.shape)} "
                             "must share (B, T) with T >= 1")
    return p, o, t, single


def anchor_mask(anchor_frames: Any, batch: int, n_frames: int) -> Tensor:
    """`(B, T)` bool of the anchor frames: `anchor_frames` is `(N,)` (every sequence), `(B, N)`, or one
    sequence of frame indices per sequence (ragged lists allowed); empty means no anchor."""
    mask = torch.zeros(batch, n_frames, dtype=torch.bool)
    if anchor_frames is None:
        return mask
    rows: Sequence[Any]
    arr = np.asarray(anchor_frames, dtype=object)
    if arr.ndim <= 1 and all(np.ndim(a) == 0 for a in arr.reshape(-1)):
        rows = [np.asarray(anchor_frames, dtype=np.int64).reshape(-1)] * batch
    else:
        rows = [np.asarray(a, dtype=np.int64).reshape(-1) for a in anchor_frames]
        if len(rows) != batch:
            raise BodyInputError(f"anchor_frames has {len(rows)} rows for {batch} sequences; give (N,) or (B, N)")
    for b, frames in enumerate(rows):
        if len(frames) and (frames.min() < 0 or frames.max() >= n_frames):
            raise BodyInputError(f"anchor_frames must lie in [0, {n_frames}), got {frames.tolist()}")
        mask[b, torch.as_tensor(frames)] = True
    return mask


def optimization_vertex_ids(body: BodyModel, stride: int) -> Tensor:
    """`(K,)` sorted vertex ids the optimiser skins: every `stride`-th vertex plus all sole vertices."""
    if stride < 1:
        raise ConfigError(f"penetration_vertex_stride must be >= 1, got {stride}")
    every = torch.arange(0, body.num_vertices, stride, device=body.device)
    return torch.unique(torch.cat([every, body.parts["soles"]]))


def penetration_tolerances(body: BodyModel, vertex_ids: Tensor, tolerance_m: float) -> Tensor:
    """`(K,)` penetration allowed per vertex of `vertex_ids`: `tolerance_m` on `RESTING_PARTS`, 0 elsewhere."""
    resting = torch.cat([body.parts[name] for name in RESTING_PARTS])
    return torch.isin(vertex_ids, resting).to(body.dtype) * float(tolerance_m)


def _positions_in(subset: Tensor, ids: Tensor) -> Tensor:
    """Positions within the sorted `subset` of the vertex ids `ids` (all of which it holds)."""
    return torch.searchsorted(subset, ids)


# ---- objective --------------------------------------------------------------------------------

class MotionObjective:
    """Every term of the objective for one batch of motions `(B, T, ...)`, with what is fixed precomputed:
    the vertex subset, the stance feet and ground heights of the initial motion, the anchor mask."""

    def __init__(self, body: BodyModel, sdf: TorchSDF, ground: Ground, pose0: Tensor, orient0: Tensor,
                 transl0: Tensor, anchors: Tensor, config: MotionOptimConfig, fps: float,
                 stance: Tensor | None = None, contiguous: Tensor | None = None) -> None:
        if not fps > 0:
            raise ConfigError(f"fps must be > 0, got {fps!r}")
        self.body, self.ground, self.config, self.fps = body, as_ground(ground), config, float(fps)
        self.sdf = losses.GridSampleSDF(sdf) if isinstance(sdf, TorchSDF) else sdf
        self.pose0, self.orient0, self.transl0, self.anchors = pose0, orient0, transl0, anchors
        self.vertex_ids = optimization_vertex_ids(body, config.penetration_vertex_stride)
        self.left = _positions_in(self.vertex_ids, body.parts["left_foot"])
        self.right = _positions_in(self.vertex_ids, body.parts["right_foot"])
        self.tolerance = penetration_tolerances(body, self.vertex_ids, config.penetration_contact_tolerance_m)
        self.active: Tensor | None = None  # (B, T, M) positions in vertex_ids the scene terms read; None: all
        self._compiled_scene: tuple | None = None  # the arrays `fused.scene_terms` reads (() where it cannot)
        #: (T - 1,) bool: frames t and t + 1 follow each other in the motion (None: all do; see `optimize.windows`)
        self.contiguous = contiguous
        with torch.no_grad():
            centroid, lowest, verts0, joints0 = self._pose(pose0, orient0, transl0)
            self.acc0 = losses.joint_acceleration(joints0) if joints0.shape[1] >= 3 else None
            # a vertex may move as fast as in the input, or up to config.max_vertex_move_m per frame
            self.allowed_move = losses.vertex_moves(verts0).clamp_min(config.max_vertex_move_m)
            if contiguous is not None:  # no jump to hold between frames that do not follow each other
                self.allowed_move[:, ~contiguous] = float("inf")
            detected = losses.detect_stance(centroid, lowest, self.ground(centroid[..., :2]), self.fps,
                                            config.stance_speed_mps, config.stance_height_m)
            self.stance = detected if stance is None else stance.reshape(detected.shape).to(torch.bool)
            self._initial = (centroid, lowest, verts0)

    def _pose(self, pose: Tensor, orient: Tensor, transl: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Foot centroids `(B, T, 2, 3)`, lowest sole heights `(B, T, 2)`, subset vertices `(B, T, K, 3)`, joints."""
        b, t = pose.shape[:2]
        out = self.body(pose.reshape(b * t, -1), orient.reshape(b * t, 6), transl.reshape(b * t, 3),
                        vertex_ids=self.vertex_ids)
        verts = out.vertices.reshape(b, t, -1, 3)
        centroid, lowest = losses.foot_points(verts, self.left, self.right)
        return centroid, lowest, verts, out.joints.reshape(b, t, -1, 3)

    @torch.no_grad()
    def needs_work(self) -> Tensor:
        """`(B, T)` bool: the frames of the initial motion that give a scene or foot term something to do — a vertex
        of the subset deeper than `config.window_depth_m` past its tolerance, no vertex within `WINDOW_GAP_M` of a
        surface, a stance foot more than `WINDOW_FOOT_GAP_M` off the ground or sliding faster than
        `WINDOW_SKATE_MPS` (between two stance frames, both count). The other terms start at 0."""
        centroid, lowest, verts = self._initial
        noise = WINDOW_NOISE_ALLOWANCE * self.ground.roughness_m()
        sdf, height = self._sdf_values(verts), verts[..., 2] - self.ground(verts[..., :2])
        deep = losses.penetration_depth(sdf, height, self.tolerance).amax(-1) > max(self.config.window_depth_m, noise)
        floating = torch.minimum(sdf.clamp_min(0.0), height.clamp_min(0.0)).amin(-1) > WINDOW_GAP_M
        off = (((lowest - self.ground(centroid[..., :2])).abs() > max(WINDOW_FOOT_GAP_M, noise)) & self.stance).any(-1)
        need = deep | floating | off
        if centroid.shape[1] >= 2:
            speed = (centroid[:, 1:, :, :2] - centroid[:, :-1, :, :2]).norm(dim=-1) * self.fps
            sliding = ((speed > WINDOW_SKATE_MPS) & self.stance[:, 1:] & self.stance[:, :-1]).any(-1)
            need[:, 1:] |= sliding
            need[:, :-1] |= sliding
        return need

    def select_active(self, verts: Tensor) -> None:
        """Per frame, the `config.scene_vertices_per_frame` vertices of the subset `verts (B, T, K, 3)` nearest
        to a surface (those past their penetration tolerance first): the only ones the scene terms can see.

        A vertex far from every surface adds nothing to penetration (its depth is 0) nor to support (its
        soft-minimum weight is exp(-gap / 2 mm)); reading the SDF at the nearest few per frame instead of all K
        is most of the optimiser's saving (docs/performance.md). Refreshed every `active_refresh_steps`."""
        m = self.config.scene_vertices_per_frame
        if m <= 0 or m >= verts.shape[2]:
            self.active = None
            return
        with torch.no_grad():
            v = verts.detach()
            gap = torch.minimum(self._sdf_values(v) + self.tolerance, v[..., 2] - self.ground(v[..., :2]))
            self.active = torch.topk(gap, m, dim=-1, largest=False, sorted=False).indices

    def terms(self, pose: Tensor, orient: Tensor, transl: Tensor, refresh: bool = False,
              full: bool = False) -> dict[str, Tensor]:
        """Each unweighted term of `TERMS`, `(B,)`. The scene terms read the active vertices of each frame
        (`select_active`, chosen anew on this iterate with `refresh`), or all of the subset with `full`."""
        centroid, lowest, verts, joints = self._pose(pose, orient, transl)
        if refresh:
            self.select_active(verts)
        ground_z = self.ground(centroid[..., :2])
        penetration, support = self._scene_terms(verts, None if full else self.active)
        return {
            "foot_contact": losses.foot_contact_loss(lowest, ground_z, self.stance),
            "foot_skate": losses.foot_skate_loss(centroid, self.stance, self.fps, self.contiguous),
            "penetration": penetration,
            "support": support,
            "smooth": losses.smoothness_loss(joints, transl, pose, self.acc0, self.contiguous),
            "jump": losses.jump_loss(verts, self.allowed_move),
            "fidelity": losses.trajectory_fidelity_loss(transl, self.transl0, orient, self.orient0),
            "pose_fidelity": losses.pose_fidelity_loss(pose, self.pose0),
            "anchor": losses.anchor_loss(pose, orient, transl, self.pose0, self.orient0, self.transl0, self.anchors),
        }

    def _compiled(self, verts: Tensor) -> tuple:
        """The arrays the compiled scene lookups read (`fused.scene_terms`): `(sdf arrays, ground arrays)` on the
        CPU with a `GridSampleSDF` and float vertices, else `()`."""
        if self._compiled_scene is None:
            sdf_arrays = fused.scene_arrays(self.sdf, verts.dtype) if verts.device.type == "cpu" else None
            self._compiled_scene = (sdf_arrays, self.ground.numpy_arrays(verts.dtype)) if sdf_arrays else ()
        return self._compiled_scene if verts.dtype in (torch.float32, torch.float64) else ()

    def _sdf_values(self, verts: Tensor) -> Tensor:
        """The scene's SDF at `verts (..., 3)` without gradient: the compiled lookup where there is one (the same
        interpolant as the `GridSampleSDF`), else the SDF module."""
        compiled = self._compiled(verts)
        if not compiled:
            return self.sdf(verts)
        values, origin, voxel = compiled[0]
        return torch.from_numpy(trilinear(values, origin, voxel, verts.detach().numpy())[0]).to(verts.dtype)

    def _scene_terms(self, verts: Tensor, active: Tensor | None) -> tuple[Tensor, Tensor]:
        """Penetration and support `(B,)` of the vertices `active (B, T, M)` (positions in the subset; None: all)
        of `verts (B, T, K, 3)`: compiled in one pass (`fused.scene_terms`) on the CPU with a `GridSampleSDF`, else
        through autograd (`losses.penetration_loss`, `losses.support_loss`) on the gathered vertices."""
        compiled = self._compiled(verts)
        if compiled:
            return fused.scene_terms(verts, self.tolerance, *compiled, self.config.support_margin_m, active=active)
        tolerance = self.tolerance
        if active is not None:
            verts = torch.gather(verts, 2, active[..., None].expand(-1, -1, -1, 3))
            tolerance = self.tolerance[active]
        sdf, height = self.sdf(verts), verts[..., 2] - self.ground(verts[..., :2])
        return (losses.penetration_loss(sdf, height, tolerance),
                losses.support_loss(sdf, height, self.config.support_margin_m))

    def total(self, terms: dict[str, Tensor]) -> Tensor:
        """`(B,)` weighted sum of the terms per sequence (summed over sequences, each is optimised as if alone)."""
        c = self.config
        weights = {"foot_contact": c.w_foot_contact, "foot_skate": c.w_foot_skate, "penetration": c.w_penetration,
                   "support": c.w_support, "smooth": c.w_smooth, "jump": c.w_jump, "fidelity": c.w_fidelity,
                   "pose_fidelity": c.w_pose_fidelity,
                   "anchor": c.w_anchor}
        return sum(weights[k] * terms[k] for k in TERMS)

    def summary(self, terms: dict[str, Tensor]) -> dict[str, float]:
        """Each term and the weighted total, averaged over sequences, as floats."""
        out = {k: float(terms[k].detach().mean()) for k in TERMS}
        out["total"] = float(self.total(terms).detach().mean())
        return out


def orthonormal_6d(x: Tensor) -> Tensor:
    """6D codes `(..., 6 n)` re-orthonormalised (the same rotations, codes of exact rotation matrices)."""
    shape = x.shape
    return pose_code.rotmat_to_6d(pose_code.sixd_to_rotmat(x.reshape(*shape[:-1], -1, 6))).reshape(shape)


def temporal_kernel(sigma_frames: float, dtype: torch.dtype = torch.float32) -> Tensor | None:
    """Normalised Gaussian taps `(2 r + 1,)`, r = ceil(2 sigma), for smoothing residuals; None for sigma <= 0."""
    if sigma_frames <= 0:
        return None
    r = int(np.ceil(2 * sigma_frames))
    taps = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=torch.float64) / sigma_frames) ** 2)
    return (taps / taps.sum()).to(dtype)


def smooth_in_time(x: Tensor, kernel: Tensor | None,
                   segments: Sequence[tuple[int, int]] | None = None) -> Tensor:
    """`x (B, T, C)` filtered along T with `kernel` (edges replicated); `x` itself for no kernel. With
    `segments` (`(start, end)` runs covering T in order) each run is filtered on its own, its own edges replicated.

    A sum of shifted copies: cheaper forward and backward than `conv1d` over B·C one-channel signals.
    """
    if kernel is None:
        return x
    r = len(kernel) // 2
    runs = [(0, x.shape[1])] if segments is None else list(segments)
    pieces = []
    for a, b in runs:
        pieces += [x[:, a:a + 1].expand(-1, r, -1), x[:, a:b], x[:, b - 1:b].expand(-1, r, -1)]
    padded = torch.cat(pieces, 1)
    t = padded.shape[1] - 2 * r
    out = padded[:, 0:t] * kernel[0]
    for k in range(1, len(kernel)):
        out = out + padded[:, k:k + t] * kernel[k]
    if len(runs) == 1:
        return out
    # output i of the padded signal is centred on its padded frame i + r: keep those of the runs' own frames
    keep, at = [], 0
    for a, b in runs:
        keep.append(torch.arange(at, at + b - a))
        at += b - a + 2 * r
    return out[:, torch.cat(keep)]


def anchor_taper(anchors: Tensor, frames: int) -> Tensor:
    """`(B, T)` float: 0 at the anchor frames of `anchors (B, T)` bool, rising linearly to 1 over `frames` on
    either side (1 everywhere for a sequence without anchors; `frames` 0: 0 at the anchors, 1 elsewhere)."""
    rows = [1.0 - anchor_pin(anchors.shape[1], np.flatnonzero(row.cpu().numpy()), frames) for row in anchors]
    return torch.as_tensor(np.stack(rows), dtype=torch.float64).reshape(anchors.shape)


class ResidualMotion:
    """The optimised motion as the input plus residuals: per-frame parameters `(B, T, C)` smoothed in time
    (`residual_sigma_frames`), times a taper that is 0 at pinned anchor frames (`pin_anchors`) and 1 from
    `anchor_taper_frames` away, so Adam's per-step noise cannot become jitter, move an anchor, or open a
    step between an anchor kept exactly and its moved neighbour. The pose features of `held_pose (D,)` get no
    residual at all."""

    def __init__(self, pose0: Tensor, orient0: Tensor, transl0: Tensor, anchors: Tensor,
                 config: MotionOptimConfig, held_pose: Tensor | None = None,
                 segments: Sequence[tuple[int, int]] | None = None) -> None:
        self.initial = (pose0, orient0, transl0)
        self.segments = segments  # smoothed each on its own (`optimize.windows`); None: one run
        self.params = [torch.zeros_like(x, requires_grad=True) for x in self.initial]
        self.kernel = temporal_kernel(config.residual_sigma_frames, pose0.dtype)
        # on the CPU the smoothing is one compiled loop each way (`fused.smooth_in_time`)
        self._compiled = None
        if self.kernel is not None and pose0.device.type == "cpu" and pose0.dtype in (torch.float32, torch.float64):
            self._compiled = (self.kernel.numpy(),
                              fused.smoothing_sources(pose0.shape[1], len(self.kernel) // 2, segments))
        self.free = (anchor_taper(anchors, config.anchor_taper_frames) if config.pin_anchors
                     else torch.ones_like(anchors, dtype=pose0.dtype)).to(pose0.dtype)[..., None]
        # (D,) 1 where the pose code may change, 0 at the held features
        self.pose_free = None if held_pose is None else (~held_pose).to(pose0.dtype)

    def motion(self, params: Sequence[Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """`(pose, global_orient, transl)`, each `(B, T, ·)`, for `params` (default: the live parameters)."""
        params = self.params if params is None else params
        if self._compiled is not None:
            deltas = [fused.smooth_in_time(r, *self._compiled) * self.free for r in params]
        else:
            deltas = [smooth_in_time(r, self.kernel, self.segments) * self.free for r in params]
        if self.pose_free is not None:
            deltas[0] = deltas[0] * self.pose_free
        return self.initial[0] + deltas[0], self.initial[1] + deltas[1], self.initial[2] + deltas[2]


def held_pose_mask(held_pose: Any, pose_dim: int) -> Tensor | None:
    """`(D,)` bool of the pose code features to hold from `held_pose` (a `(D,)` bool mask, or None: none)."""
    if held_pose is None:
        return None
    arr = np.asarray(held_pose.detach().cpu() if isinstance(held_pose, Tensor) else held_pose)
    if arr.dtype != np.bool_ or arr.shape != (pose_dim,):
        raise BodyInputError(f"held_pose must be a ({pose_dim},) bool mask over the pose code, got {arr.dtype} "
                             f"{tuple(arr.shape)}")
    mask = torch.as_tensor(arr)
    return mask if bool(mask.any()) else None


def work_windows(whole: MotionObjective) -> FrameWindows | None:
    """The stretches of `whole`'s motion the Adam steps pose (`optimize.windows`, `config.window_margin_frames`
    either side of a frame that `needs_work`, in any sequence of the batch); None: every frame."""
    config = whole.config
    if config.window_margin_frames <= 0:
        return None
    windows = FrameWindows.around(whole.needs_work().any(0).numpy(), config.window_margin_frames,
                                  2 * config.anchor_taper_frames)
    return None if windows.complete else windows


def work_objective(whole: MotionObjective, windows: FrameWindows | None,
                   held: Tensor | None = None) -> tuple[MotionObjective, "ResidualMotion"]:
    """The objective and residual the Adam steps work on: `whole`'s, or those of the `windows`' frames laid end to
    end (their joins pinned as anchors, the terms blind across them, each stretch smoothed on its own)."""
    if windows is None:
        return whole, ResidualMotion(whole.pose0, whole.orient0, whole.transl0, whole.anchors, whole.config, held)
    cut = lambda x: x[:, windows.index]  # noqa: E731
    mask = cut(whole.anchors) | windows.pins[None]
    p, o, t = cut(whole.pose0), cut(whole.orient0), cut(whole.transl0)
    objective = MotionObjective(whole.body, whole.sdf, whole.ground, p, o, t, mask, whole.config, whole.fps,
                                cut(whole.stance), windows.contiguous)
    return objective, ResidualMotion(p, o, t, mask, whole.config, held, windows.segments)


def optimize_motion(body: BodyModel, sdf: TorchSDF, ground: Ground, pose: Any, global_orient: Any, transl: Any,
                    anchor_frames: Any = (), config: MotionOptimConfig = DEFAULT_MOTION_OPTIM,
                    fps: float = 30.0, stance: Any | None = None, held_pose: Any | None = None) -> MotionOptimResult:
    """Optimise a synthesized motion (or B of them at once) against the scene.

    `pose (T, D)`, `global_orient (T, 6)`, `transl (T, 3)` (or `(B, T, ...)`), numpy or torch;
    `ground`: the scene's `FloorMaps`, a `GroundHeight` or a flat floor height; `anchor_frames`: the
    frames `(N,)` (or `(B, N)`) of the interaction anchors, kept exactly (`pin_anchors`) or by the
    anchor term. Adam (`config.lr`) for `config.iterations` steps on smoothed residuals added to the
    input, on the frames that need work and `config.window_margin_frames` either side (`work_windows`; the other
    frames are returned as they came); the iterate with the lowest objective is returned (never worse than the
    input). No
    randomness: the same input gives the same output. CPU, in the body's dtype. `stance (…, T, 2)` bool:
    the feet the contact and skate terms hold (default: those the input has slow and low). `held_pose (D,)`
    bool: pose code features the steps leave as the input has them (`MotionCompletion.static_pose_features`:
    what no training motion varies; Adam's normalised steps moved those bones by degrees that no term asked
    for). Held before the codes are re-orthonormalised: exact for a bone held whole and for a hinge (a knee
    whose off-axis components are held), close for other partly held bones.
    """
    t0 = time.perf_counter()
    pose0, orient0, transl0, single = _inputs(body, pose, global_orient, transl)
    mask = anchor_mask(anchor_frames, pose0.shape[0], pose0.shape[1])
    stance_t = None if stance is None else torch.as_tensor(np.asarray(stance), dtype=torch.bool)
    whole = MotionObjective(body, sdf, ground, pose0, orient0, transl0, mask, config, fps, stance_t)
    with torch.no_grad():
        before = whole.summary(whole.terms(pose0, orient0, transl0, full=True))
    held = held_pose_mask(held_pose, pose0.shape[-1])
    windows = work_windows(whole)
    if windows is not None and not len(windows.index):  # nothing to do: the input, as the best iterate would be
        p, o, t, iterations = pose0, orient0, transl0.clone(), 0
    else:
        p, o, t = _adam_steps(*work_objective(whole, windows, held), config)
        if windows is not None:  # the worked stretches back into the whole motion
            parts = []
            for whole_x, x in zip((pose0, orient0, transl0), (p, o, t)):
                merged = whole_x.clone()
                merged[:, windows.index] = x
                parts.append(merged)
            p, o, t = parts
        iterations = config.iterations
    with torch.no_grad():
        p, o = orthonormal_6d(p), orthonormal_6d(o)
        after = whole.summary(whole.terms(p, o, t, full=True))
    squeeze = (lambda x: x[0]) if single else (lambda x: x)  # noqa: E731
    return MotionOptimResult(pose=squeeze(p), global_orient=squeeze(o), transl=squeeze(t),
                             stance=squeeze(whole.stance), losses_before=before, losses_after=after,
                             seconds=time.perf_counter() - t0, iterations=iterations)


def _adam_steps(objective: MotionObjective, residual: ResidualMotion,
                config: MotionOptimConfig) -> tuple[Tensor, Tensor, Tensor]:
    """`config.iterations` Adam steps on `residual` against `objective`; the motion of the iterate with the lowest
    objective per sequence (the input when no step improved on it)."""
    optimiser = torch.optim.Adam(residual.params, lr=config.lr)
    best = torch.full((len(residual.params[0]),), float("inf"), dtype=residual.params[0].dtype)
    best_params = [x.detach().clone() for x in residual.params]
    for step in range(config.iterations + 1):  # the last pass only scores the last step
        optimiser.zero_grad(set_to_none=True)
        with torch.set_grad_enabled(step < config.iterations):
            terms = objective.terms(*residual.motion(), refresh=step % config.active_refresh_steps == 0)
            total = objective.total(terms)  # (B,)
        better = total.detach() < best  # per sequence: keep the parameters that gave its lowest loss so far
        if bool(better.any()):
            best = torch.where(better, total.detach(), best)
            best_params = [torch.where(better[:, None, None], x.detach(), b)
                           for x, b in zip(residual.params, best_params)]
        if step < config.iterations:
            total.sum().backward()
            optimiser.step()
    with torch.no_grad():
        return residual.motion(best_params)


@dataclass(frozen=True)
class FinalMotion:
    """A sequence after (optional) optimisation as float32 numpy arrays: what the outputs are made of."""

    transl: np.ndarray  #: (T, 3)
    global_orient: np.ndarray  #: (T, 6)
    pose: np.ndarray  #: (T, D)
    losses_before: dict[str, float]  #: empty when not optimised
    losses_after: dict[str, float]
    #: (T',) the input frame (fractional) each frame was taken at when `retime` slowed the motion down, else None
    times: np.ndarray | None = None


def optimize_sequence(body: BodyModel, sdf: TorchSDF, ground: Ground, pose: Any, global_orient: Any, transl: Any,
                      anchor_frames: Any, fps: float, config: MotionOptimConfig = DEFAULT_MOTION_OPTIM,
                      enabled: bool = True, held_pose: Any | None = None) -> FinalMotion:
    """One sequence `(T, ...)` as numpy: planted feet (`footplant.plant_feet`, `config.plant`), then
    `optimize_motion` holding the planted feet, then the same footprints once more (the Adam steps move
    feet by millimetres), faded out where that would move a vertex more than `config.replant_max_m`
    (`small_correction`), then the settling, then more frames where a vertex moves further than
    `config.retime_max_move_m` in one (`retime`: `FinalMotion.times` says which input frame each frame is
    taken at). The input unchanged when not `enabled`. `held_pose (D,)` bool: pose code features the Adam
    steps leave as they are (`optimize_motion`)."""
    as_np = lambda x: x.detach().numpy() if isinstance(x, Tensor) else np.asarray(x)  # noqa: E731
    if not enabled:
        return FinalMotion(as_np(transl), as_np(global_orient), as_np(pose), {}, {})
    lookup = GridSampleSDF(sdf) if isinstance(sdf, TorchSDF) else sdf

    def clearance(points: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return lookup(torch.as_tensor(points, dtype=body.dtype)).double().numpy()

    planted = plant_feet(body, ground, as_np(pose), as_np(global_orient), as_np(transl), fps, config.plant,
                         clearance=clearance, anchor_frames=anchor_frames)
    if config.iterations == 0:
        p, o, t, times = retime(body, planted.pose, planted.global_orient, planted.transl, anchor_frames,
                                config.retime_max_move_m)
        return FinalMotion(t, o, p, {}, {}, times)
    stance = planted.stance if planted.targets is not None else None
    res = optimize_motion(body, sdf, ground, planted.pose, planted.global_orient, planted.transl, anchor_frames, config,
                          fps, stance, held_pose)
    p, o, t = (as_np(x).astype(np.float32) for x in (res.pose, res.global_orient, res.transl))
    if planted.targets is not None:  # the same footprints, without adding the pelvis bob a second time
        again = plant_feet(body, ground, p, o, t, fps, config.plant,
                           targets=dataclasses.replace(planted.targets, bob=np.zeros_like(planted.targets.bob)),
                           anchor_frames=anchor_frames)
        p, t = small_correction(body, (p, o, t), (again.pose, again.global_orient, again.transl),
                                config.replant_max_m)
    if config.settle_margin_m > 0:
        t = settle_onto_support(body, lookup, ground, p, o, t, anchor_frames, config.settle_margin_m,
                                config.anchor_taper_frames)
    p, o, t, times = retime(body, p, o, t, anchor_frames, config.retime_max_move_m)
    return FinalMotion(t, o, p, dict(res.losses_before), dict(res.losses_after), times)


@torch.no_grad()
def small_correction(body: BodyModel, before: tuple[np.ndarray, ...], after: tuple[np.ndarray, ...],
                     max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """`(pose, transl)` of `after` where it moves no vertex more than `max_m` from `before` (each a
    `(pose, global_orient, transl)` of one motion with the same root orientation), else blended back towards
    `before` by `max_m` / that move (the weight minimum-filtered over ±3 frames, then Gaussian-smoothed, σ 2
    frames: no new step; next to a faded stretch a frame can keep up to about 1.5 × `max_m`).

    The second planting after the Adam steps is there for the millimetres the steps moved the stance feet;
    where the steps moved the body out of furniture, pulling its legs back onto the footprints undid that
    and threw the leg in one frame (0.17 m)."""
    if max_m <= 0:
        return after[0], after[2]
    as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=body.dtype)  # noqa: E731
    v0 = body(as_t(before[0]), as_t(before[1]), as_t(before[2])).vertices
    v1 = body(as_t(after[0]), as_t(after[1]), as_t(after[2])).vertices
    moved = (v1 - v0).norm(dim=-1).amax(-1).double().numpy()
    weight = np.clip(max_m / np.maximum(moved, 1e-12), 0.0, 1.0)
    weight = ndimage.gaussian_filter1d(ndimage.minimum_filter1d(weight, 7, mode="nearest"), 2.0, mode="nearest")
    w = weight[:, None]
    pose = orthonormal_6d(torch.as_tensor((1 - w) * np.asarray(before[0], np.float64)
                                          + w * np.asarray(after[0], np.float64))).numpy()
    transl = (1 - w) * np.asarray(before[2], np.float64) + w * np.asarray(after[2], np.float64)
    return pose.astype(np.float32), transl.astype(np.float32)


#: frames either side of a frame that `settle_onto_support` smooths its drops over
SETTLE_HALF_WINDOW = 3


@torch.no_grad()
def settle_onto_support(body: BodyModel, sdf: Any, ground: Ground, pose: np.ndarray, global_orient: np.ndarray,
                        transl: np.ndarray, anchor_frames: Any, margin_m: float, taper_frames: int = 0) -> np.ndarray:
    """`transl (T, 3)` lowered where the body floats: a frame whose nearest vertex (all vertices) is more than
    `margin_m` from every surface (the SDF, the floor as a half-space) comes down by that gap less `margin_m`.

    Safe by construction: each vertex moves by less than its distance to the nearest surface, so none can
    enter the scene. The drops are the allowances smoothed in time (a Gaussian over ±`SETTLE_HALF_WINDOW`
    frames), capped by each frame's own allowance, zero at the anchor frames (kept exactly) and rising from
    there over `taper_frames` (`footplant.anchor_pin`). Cheap: one forward pass without gradients."""
    t = len(transl)
    verts = body(torch.as_tensor(pose, dtype=body.dtype), torch.as_tensor(global_orient, dtype=body.dtype),
                 torch.as_tensor(transl, dtype=body.dtype)).vertices  # (T, V, 3)
    height = verts[..., 2] - as_ground(ground)(verts[..., :2])
    gap = torch.minimum(sdf(verts), height).amin(1).double().numpy()
    drop = np.clip(gap - margin_m, 0.0, None)
    frames = np.asarray(anchor_frames, dtype=np.int64).reshape(-1)
    drop[frames[(frames >= 0) & (frames < t)]] = 0.0
    if not drop.any():
        return transl
    r = SETTLE_HALF_WINDOW
    taps = np.exp(-0.5 * (np.arange(-r, r + 1) / (r / 2)) ** 2)
    smooth = np.convolve(np.pad(drop, r, mode="edge"), taps / taps.sum(), mode="valid")
    ramp = 1.0 - anchor_pin(t, frames[(frames >= 0) & (frames < t)], taper_frames)  # no step next to an anchor
    out = np.array(transl, dtype=np.float32, copy=True)
    out[:, 2] -= (np.minimum(smooth, drop) * ramp).astype(np.float32)
    return out


# ---- metrics ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PenetrationStats:
    """Scene penetration of posed bodies: depths in metres (>= 0), over all vertices of every frame."""

    mean_m: float  #: mean over frames of the deepest vertex's depth (0 for a frame that touches nothing)
    max_m: float  #: deepest vertex over all frames
    non_collision: float  #: fraction of vertices with SDF >= 0 (docs/design.md, "Metrics")


@torch.no_grad()
def _posed(body: BodyModel, pose: Any, global_orient: Any, transl: Any, vertex_ids: Tensor | None,
           chunk: int) -> tuple[Tensor, int]:
    """Vertices `(B·T, K, 3)` of every frame (in chunks of `chunk` frames) and the batch size B."""
    p, o, t, _ = _inputs(body, pose, global_orient, transl)
    b = p.shape[0]
    p, o, t = p.reshape(-1, p.shape[-1]), o.reshape(-1, 6), t.reshape(-1, 3)
    out = [body(p[s:s + chunk], o[s:s + chunk], t[s:s + chunk], vertex_ids=vertex_ids).vertices
           for s in range(0, len(p), chunk)]
    return torch.cat(out), b


@torch.no_grad()
def penetration_stats(body: BodyModel, sdf: TorchSDF, pose: Any, global_orient: Any, transl: Any,
                      ground: Ground | None = None, vertex_ids: Tensor | None = None,
                      chunk: int = 256) -> PenetrationStats:
    """Penetration of a motion `(T, ...)` or `(B, T, ...)` into the scene, over all body vertices
    (or `vertex_ids`), no tolerance for any part: the SDF depth, or with `ground` the optimiser's
    `losses.penetration_depth` (depth below the ground counts in full: a thin floor slab's SDF
    underestimates a foot sunk deeper than half its thickness). `non_collision` is SDF-only."""
    verts, _ = _posed(body, pose, global_orient, transl, vertex_ids, chunk)
    lookup = GridSampleSDF(sdf) if isinstance(sdf, TorchSDF) else sdf
    d = torch.cat([lookup(verts[s:s + chunk]) for s in range(0, len(verts), chunk)])  # (B·T, K)
    if ground is None:
        depth = torch.relu(-d)
    else:
        depth = losses.penetration_depth(d, verts[..., 2] - as_ground(ground)(verts[..., :2]))
    per_frame = depth.amax(1)
    return PenetrationStats(mean_m=float(per_frame.mean()), max_m=float(per_frame.max()),
                            non_collision=float((d >= 0).to(torch.float64).mean()))


@torch.no_grad()
def foot_points_of(body: BodyModel, pose: Any, global_orient: Any, transl: Any) -> tuple[Tensor, Tensor]:
    """Sole centroids `(B, T, 2, 3)` and lowest sole heights `(B, T, 2)` (left, right) of a motion."""
    parts = body.parts
    ids = torch.unique(torch.cat([parts["left_foot"], parts["right_foot"]]))
    verts, b = _posed(body, pose, global_orient, transl, ids, 512)
    return losses.foot_points(verts.reshape(b, -1, len(ids), 3), _positions_in(ids, parts["left_foot"]),
                              _positions_in(ids, parts["right_foot"]))


@torch.no_grad()
def detect_stance(body: BodyModel, ground: Ground, pose: Any, global_orient: Any, transl: Any, fps: float,
                  config: MotionOptimConfig = DEFAULT_MOTION_OPTIM) -> Tensor:
    """`(…, T, 2)` bool stance feet (left, right) of a motion, by the optimiser's rule
    (`losses.detect_stance` with `config.stance_speed_mps` and `config.stance_height_m`)."""
    if not fps > 0:
        raise ConfigError(f"fps must be > 0, got {fps!r}")
    centroid, lowest = foot_points_of(body, pose, global_orient, transl)
    stance = losses.detect_stance(centroid, lowest, as_ground(ground)(centroid[..., :2]), float(fps),
                                  config.stance_speed_mps, config.stance_height_m)
    return stance[0] if np.ndim(pose) == 2 else stance


@torch.no_grad()
def foot_skate_m(body: BodyModel, ground: Ground, pose: Any, global_orient: Any, transl: Any, fps: float,
                 stance: Any | None = None, config: MotionOptimConfig = DEFAULT_MOTION_OPTIM) -> float:
    """Mean horizontal speed (m/s) of stance feet: over the steps t -> t+1 where a foot is in stance at
    both frames, |Δxy| · fps of its sole centroid; 0.0 when no foot is ever in stance.

    Stance by default is `detect_stance` of this motion (slower than `config.stance_speed_mps`, at most
    `config.stance_height_m` above the ground), so the value is at most that speed: it measures how
    much planted feet slide, not how fast feet swing. Pass `stance (…, T, 2)` bool (e.g.
    `MotionOptimResult.stance`) to measure the same feet before and after optimisation.
    (`metrics.motion.foot_skating` is the height-only variant, which counts low swinging feet too.)
    """
    if not fps > 0:
        raise ConfigError(f"fps must be > 0, got {fps!r}")
    centroid, lowest = foot_points_of(body, pose, global_orient, transl)
    if stance is None:
        contact = losses.detect_stance(centroid, lowest, as_ground(ground)(centroid[..., :2]), float(fps),
                                       config.stance_speed_mps, config.stance_height_m)
    else:
        contact = torch.as_tensor(np.asarray(stance), dtype=torch.bool).reshape(lowest.shape)
    both = contact[:, 1:] & contact[:, :-1]
    if not bool(both.any()):
        return 0.0
    speed = (centroid[:, 1:, :, :2] - centroid[:, :-1, :, :2]).norm(dim=-1) * float(fps)
    return float(speed[both].to(torch.float64).mean())
