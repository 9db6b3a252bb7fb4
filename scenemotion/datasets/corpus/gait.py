"""Procedural walking along a path: footsteps, planted stance feet, leg IK, arm swing, pelvis bob.

The pelvis follows the path at a speed that eases in and out; footsteps alternate along the path
every `step_m`, offset to either side; a foot is planted (its ankle fixed in the world) from the
moment the pelvis is half a step before its footstep until half a step after, and swings to its
next footstep on a low arc in between. Two-bone IK then gives hip and knee rotations, and the foot
is kept parallel to the floor, so stance feet do not slide. Where a straight leg would not reach its
foot (the back foot late in a stance, the outer foot at a turn) the pelvis lowers, smoothly, instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenemotion.datasets.corpus.kinematics import heading_yaw, rotations_about_x, smoothstep, two_bone_ik, yaw_matrix
from scenemotion.datasets.corpus.poses import axis_rotation, stand_pose
from scenemotion.planning.smoothing import resample


@dataclass(frozen=True)
class GaitStyle:
    """Walking parameters, drawn per walk from a generator by `GaitStyle.sample`."""

    speed_mps: float = 1.0
    step_m: float = 0.5
    foot_lateral_m: float = 0.1
    lift_m: float = 0.06
    pelvis_drop_m: float = 0.05  #: the pelvis walks this much lower than standing (knees soft)
    bob_m: float = 0.012
    arm_swing_deg: float = 18.0
    lean_deg: float = 4.0

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "GaitStyle":
        speed = rng.uniform(0.7, 1.15)
        return cls(speed_mps=speed, step_m=float(np.clip(0.42 * speed + rng.uniform(0.02, 0.1), 0.35, 0.56)),
                   foot_lateral_m=rng.uniform(0.08, 0.12), lift_m=rng.uniform(0.04, 0.08),
                   pelvis_drop_m=rng.uniform(0.04, 0.06), bob_m=rng.uniform(0.006, 0.016),
                   arm_swing_deg=rng.uniform(8, 28), lean_deg=rng.uniform(0, 7))


@dataclass(frozen=True)
class RigGeometry:
    """What the gait needs of the rest skeleton: root and hip/knee/ankle positions (3,) per side."""

    root: np.ndarray
    hip: dict[str, np.ndarray]
    knee: dict[str, np.ndarray]
    ankle: dict[str, np.ndarray]

    @classmethod
    def from_joints(cls, joint_names: tuple[str, ...], rest_joints: np.ndarray) -> "RigGeometry":
        j = {n: rest_joints[i] for i, n in enumerate(joint_names)}
        return cls(root=j["root"], hip={s: j[f"upperleg01.{s}"] for s in "LR"},
                   knee={s: j[f"lowerleg01.{s}"] for s in "LR"}, ankle={s: j[f"foot.{s}"] for s in "LR"})


@dataclass
class WalkFrames:
    """Per-frame root rotation (T, 3, 3), root position (T, 3), local bone rotations (T, N, 3, 3)."""

    root: np.ndarray
    transl: np.ndarray
    local: np.ndarray


#: arc length over which a walk turns from the standing yaw to the path's heading
TURN_IN_M = 0.6
#: the body turns at most this much per metre walked (sharp path corners and U-turns are rounded off)
MAX_TURN_DEG_PER_M = 240.0


def rate_limited(yaw: np.ndarray, arc: np.ndarray, max_rad_per_m: float) -> np.ndarray:
    """`yaw` (P,) along arc lengths `arc` (P,), following its target from the first value while changing by
    at most `max_rad_per_m` per metre walked (the body lags a sharp corner a little, as people do)."""
    out = np.asarray(yaw, np.float64).copy()
    ds = np.abs(np.diff(arc))
    for k in range(1, len(out)):
        lim = max_rad_per_m * ds[k - 1]
        out[k] = out[k - 1] + np.clip(yaw[k] - out[k - 1], -lim, lim)
    return out


#: a leg reaches at most this share of its length (the pelvis lowers where it would reach farther)
REACH = 0.97


def leg_length(rig: RigGeometry, side: str) -> float:
    """Hip to knee plus knee to ankle of the rest skeleton (m)."""
    return float(np.linalg.norm(rig.knee[side] - rig.hip[side]) + np.linalg.norm(rig.ankle[side] - rig.knee[side]))


def reach_drop(hip: np.ndarray, ankle: np.ndarray, reach_m: float) -> np.ndarray:
    """How far (T,) the hips (T, 3) must come down for the ankles (T, 3) to lie within `reach_m` of them."""
    delta = hip - ankle
    horizontal = np.linalg.norm(delta[:, :2], axis=1)
    height = np.sqrt(np.clip(reach_m ** 2 - horizontal ** 2, 0.0, None))
    return np.clip(delta[:, 2] - height, 0.0, None)


def smooth_drop(drop: np.ndarray, frames: int = 6) -> np.ndarray:
    """A smooth pelvis drop (T,) at least `drop` (T,) everywhere: a running maximum over ± `frames`, then a
    moving average of the same width (which stays above the original: every average window lies inside
    the maximum's)."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    if not drop.any():
        return drop
    wide = maximum_filter1d(drop, size=2 * frames + 1, mode="nearest")
    return np.maximum(uniform_filter1d(wide, size=frames + 1, mode="nearest"), drop)


def _speed_profile(length_m: float, speed: float, fps: float, ease_s: float = 0.6) -> np.ndarray:
    """Arc length (T,) per frame: speed eases up over `ease_s`, cruises, eases down, ending at `length_m`."""
    ease = min(ease_s, length_m / speed)
    duration = length_m / speed + ease  # each ramp runs at half speed on average
    n = max(2, int(np.ceil(duration * fps)) + 1)
    t = np.linspace(0.0, 1.0, n)
    ramp = float(np.clip(ease / duration, 1e-3, 0.5))
    v = np.where(t < ramp, smoothstep(t / ramp), np.where(t > 1 - ramp, smoothstep((1 - t) / ramp), 1.0))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return s / s[-1] * length_m


def walk(path_xy: np.ndarray, floor_z: float, start_yaw: float, bone_names: tuple[str, ...], rig: RigGeometry,
         rng: np.random.Generator, fps: float = 30.0, style: GaitStyle | None = None) -> WalkFrames:
    """Walk along `path_xy` (P, 2), starting and ending with the feet side by side."""
    style = style or GaitStyle.sample(rng)
    path = resample(np.asarray(path_xy, dtype=np.float64), 0.02)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    sigma = _speed_profile(length, style.speed_mps, fps)
    tangent = np.gradient(path, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    path_yaw = np.unwrap(heading_yaw(tangent))
    path_yaw += 2 * np.pi * np.round((start_yaw - path_yaw[0]) / (2 * np.pi))  # the start yaw's branch
    # the body faces along the path, turning from its standing yaw over the first TURN_IN_M of the walk
    turn_m = max(min(TURN_IN_M, 0.5 * length), 1e-6)
    path_yaw += (start_yaw - path_yaw[0]) * (1.0 - smoothstep(np.clip(arc / turn_m, 0.0, 1.0)))
    path_yaw = rate_limited(path_yaw, arc, np.radians(MAX_TURN_DEG_PER_M))

    def at(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = np.stack([np.interp(s, arc, path[:, k]) for k in range(2)], axis=-1)
        return xy, np.interp(s, arc, path_yaw)

    pelvis_xy, yaw = at(sigma)
    n_steps = max(1, int(round(length / style.step_m)))
    step = length / n_steps
    # footsteps: right foot stays at 0, left steps first; a_j = j * step; the last foot joins the other at the end
    foot_of = ["R"] + ["L" if j % 2 else "R" for j in range(1, n_steps + 1)]
    a = np.arange(n_steps + 1) * step
    last_other = "L" if foot_of[-1] == "R" else "R"
    foot_of.append(last_other)
    a = np.append(a, length)

    def foot_world(s: float, side: str) -> np.ndarray:
        xy, y = at(np.array([s]))
        left = np.array([np.cos(y[0]), np.sin(y[0])])  # the body's +x (its left) in the world
        offset = style.foot_lateral_m * (1 if side == "L" else -1)
        return np.array([*(xy[0] + offset * left), floor_z + rig.ankle[side][2]])

    T = len(sigma)
    ankles = {s: np.zeros((T, 3)) for s in "LR"}
    foot_yaw = {s: np.zeros(T) for s in "LR"}
    lift = {s: np.zeros(T) for s in "LR"}
    prev = {"L": 0.0, "R": 0.0}  # arc length of each foot's current footstep (both start at 0)
    for s in "LR":
        ankles[s][:] = foot_world(0.0, s)
        foot_yaw[s][:] = yaw[0]
    margin = 0.08 * step  # double support on either side of a swing
    for j in range(1, len(a)):
        side, target = foot_of[j], a[j]
        other = a[j - 1]
        lo = max(0.0, other - step / 2 + margin) if j < len(a) - 1 else max(0.0, length - step / 2)
        hi = min(length, other + step / 2 - margin) if j < len(a) - 1 else length
        if j == 1:
            lo, hi = 0.0, min(length, step / 2)
        src, dst = foot_world(prev[side], side), foot_world(target, side)
        src_yaw, dst_yaw = at(np.array([prev[side]]))[1][0], at(np.array([target]))[1][0]
        frames = np.flatnonzero(sigma >= lo)  # from this swing on (later swings overwrite their own frames)
        u = np.ones(len(frames)) if hi <= lo else np.clip((sigma[frames] - lo) / (hi - lo), 0, 1)
        e = smoothstep(u)
        ankles[side][frames] = src + e[:, None] * (dst - src)
        foot_yaw[side][frames] = src_yaw + e * (dst_yaw - src_yaw)
        lift[side][frames] = np.where((u > 0) & (u < 1), style.lift_m * np.sin(np.pi * u), 0.0)
        prev[side] = target

    # pelvis: lower while walking, bobbing twice per stride, with the ease of the speed profile
    speed = np.gradient(sigma) * fps
    moving = np.clip(speed / max(style.speed_mps, 1e-6), 0, 1)
    bob = style.bob_m * np.cos(2 * np.pi * sigma / step)
    pelvis_z = floor_z + rig.root[2] - moving * (style.pelvis_drop_m + bob)
    root = yaw_matrix(yaw)
    # lower the pelvis where a straight leg would not reach its foot (the back foot late in a stance, at
    # turns): a leg held straight drags its foot and snaps the knee when the target comes back in reach
    targets = {side: ankles[side] + np.column_stack([np.zeros((T, 2)), lift[side]]) for side in "LR"}
    drop = np.zeros(T)
    for side in "LR":
        hip0 = np.column_stack([pelvis_xy, pelvis_z]) + np.einsum("tij,j->ti", root, rig.hip[side] - rig.root)
        drop = np.maximum(drop, reach_drop(hip0, targets[side], REACH * leg_length(rig, side)))
    pelvis_z = pelvis_z - smooth_drop(drop)
    transl = np.column_stack([pelvis_xy, pelvis_z])

    local = np.tile(stand_pose(bone_names, rng).rotations, (T, 1, 1, 1))
    index = {n: i for i, n in enumerate(bone_names)}
    lean = axis_rotation("x", style.lean_deg / 5)
    for b in ("spine05", "spine04", "spine03", "spine02", "spine01"):
        local[:, index[b]] = moving[:, None, None] * (lean - np.eye(3)) + local[:, index[b]]
    # a leg is furthest forward as its foot lands, at sigma = (j - 1/2) step: the same-side arm is then back
    phase = np.pi * sigma / step
    for side, sign in (("L", 1.0), ("R", -1.0)):
        hip_world = transl + np.einsum("tij,j->ti", root, rig.hip[side] - rig.root)
        target_world = targets[side]
        target_local = np.einsum("tji,tj->ti", root, target_world - hip_world)  # into the pelvis frame
        hip, knee, _ = two_bone_ik(rig.knee[side] - rig.hip[side], rig.ankle[side] - rig.knee[side], target_local)
        local[:, index[f"upperleg01.{side}"]] = hip
        local[:, index[f"upperleg02.{side}"]] = np.eye(3)
        local[:, index[f"lowerleg01.{side}"]] = knee
        local[:, index[f"lowerleg02.{side}"]] = np.eye(3)
        # foot parallel to the floor, turned to its own yaw: R_root R_hip R_knee R_foot = Rz(foot_yaw)
        want = np.einsum("tji,tjk->tik", root, yaw_matrix(foot_yaw[side]))
        local[:, index[f"foot.{side}"]] = np.einsum("tji,tjk->tik", hip @ knee, want)
        # arms swing opposite to the leg on the same side
        swing = style.arm_swing_deg * moving * np.sin(phase) * sign  # positive about +x swings back
        upper = local[:, index[f"upperarm01.{side}"]]
        local[:, index[f"upperarm01.{side}"]] = np.einsum("tij,tjk->tik", rotations_about_x(swing), upper)
    return WalkFrames(root=root, transl=transl, local=local)
