"""Procedural walking along a path: footsteps, planted stance feet that roll heel to toe, leg IK, arm swing,
pelvis bob and sway.

The pelvis follows the path at a speed that eases in and out; footsteps alternate along the path
every `step_m`, offset to either side. A foot is on the floor from the moment the pelvis is about
half a step before its footstep until about half a step after (60 % of the gait cycle, as in people):
it lands on the heel with the toes up and rolls flat about the heel, stays flat, then lifts the heel
and rolls about the toe tip (push-off), so the part of the sole touching the floor never slides. It
then swings to its next footstep: the toe lifts, the foot pitches toes-down early in the swing (the
ankle peaks there) and toes-up before the heel strikes. Two-bone IK gives hip and knee rotations.
The pelvis is highest over the stance foot (mid-stance) and lowest in double support, and sways
toward the stance foot. Where a straight leg would not reach its foot (the back foot late in a
stance, the outer foot at a turn) the pelvis lowers, smoothly, instead.

The parameter ranges of `GaitStyle.sample` follow textbook walking (Perry & Burnfield, Gait Analysis,
2010: heel strike 0 %, foot flat ~10 %, heel off ~35 %, toe off 60 % of the cycle; cadence ~85-105
steps/min at 0.7-1.15 m/s; pelvis bob and sway ~3-5 cm peak-to-peak) and the CMU walking of
subject 1 (`benchmarks/gait.py` compares them with `scenemotion.metrics.gait`).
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
    step_m: float = 0.61  #: footstep spacing along the path (heel strike to heel strike of the other foot)
    foot_lateral_m: float = 0.085  #: ankle off the path centre line, either side
    lift_m: float = 0.04  #: peak height of the swing foot's lowest point above the floor
    pelvis_drop_m: float = 0.035  #: the pelvis walks this much lower than standing, on average (knees soft)
    bob_m: float = 0.015  #: pelvis up and down about that: highest at mid-stance (half the peak-to-peak)
    sway_m: float = 0.02  #: pelvis toward the stance foot at mid-stance (half the peak-to-peak)
    heel_strike_deg: float = 10.0  #: toes up as the heel lands
    toe_off_deg: float = 20.0  #: heel up as the toe leaves the floor (the roll about the toe tip)
    swing_pitch_deg: float = 42.0  #: toes down early in the swing
    arm_swing_deg: float = 18.0
    lean_deg: float = 4.0

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "GaitStyle":
        """A style drawn with eight uniform draws, as the gait always has (so a gait change leaves the rest of an
        episode's random stream, and with it the corpus's other actions, as it was); the foot angles and the sway
        follow the speed (people roll further heel to toe, and sway less, the faster they walk)."""
        # indoor walking; the swing ankle peaks at ~3.5x the walking speed (people: ~4.5 m/s at 1.3 m/s), and the
        # corpus keeps every joint under 5 m/s, so faster walks are left out
        speed = rng.uniform(0.7, 1.15)
        fast = (speed - 0.7) / 0.45  # 0 at the slowest, 1 at the fastest
        # step length grows with speed, cadence too: ~85 steps/min at 0.7 m/s, ~104 at 1.15 m/s
        step = float(np.clip(0.26 + 0.35 * speed + rng.uniform(-0.04, 0.04), 0.45, 0.72))
        lateral, lift = rng.uniform(0.07, 0.1), rng.uniform(0.03, 0.05)
        return cls(speed_mps=speed, step_m=step, foot_lateral_m=lateral, lift_m=lift,
                   pelvis_drop_m=rng.uniform(0.025, 0.045), bob_m=rng.uniform(0.01, 0.02),
                   sway_m=lateral * (0.36 - 0.1 * fast), heel_strike_deg=6 + 6 * fast, toe_off_deg=16 + 6 * fast,
                   swing_pitch_deg=36 + 6 * fast + 6 * (lift - 0.03) / 0.02,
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


#: the sole about the ankle in the rest pose (the foot faces -y): its toe tip this far ahead of the ankle and
#: the back of its heel this far behind, both at the floor, the rig's rest ankle height below it (Anny's sole)
TOE_M = 0.21
HEEL_M = 0.03
#: double support on either side of a swing, as a share of a step of arc length (swing: 1 - 2 x this of a step,
#: 42 % of the gait cycle; stance 58 %)
DOUBLE_SUPPORT = 0.08
#: heel strike to foot flat (the roll about the heel), and heel off to toe off (about the toe tip), as
#: shares of a stride (two steps) of arc length: foot flat at ~8 %, heel off at ~34 %, toe off at 58 %
HEEL_ROLL = 0.08
TOE_ROLL = 0.24
#: the first and last share of a swing: the toe lifts off / the heel sets down straight up and down, to
#: `CLEAR_M`, so that nothing of the foot moves along the floor while it touches it
LIFT_OFF = 0.04
CLEAR_M = 0.012
#: share of the swing's travel over which the foot speeds up (and, at its end, slows down): a flat-topped speed
#: profile, whose peak (1 / (1 - ACCEL) x the mean) is lower than a smoothstep's (1.5 x)
ACCEL = 0.25


def _travel(v: np.ndarray, accel: float = ACCEL) -> np.ndarray:
    """Share of the way (0 to 1) at progress `v` in [0, 1] with a speed that rises over `accel`, stays, and falls."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0)

    def rise(x):  # integral of smoothstep from 0 to x (x in [0, 1]), times accel
        return accel * (x ** 3 - 0.5 * x ** 4)

    head = rise(np.clip(v / accel, 0, 1))
    mid = 0.5 * accel + (v - accel)
    out = np.where(v < accel, head, np.where(v > 1 - accel, (1 - accel) - rise(np.clip((1 - v) / accel, 0, 1)), mid))
    return out / (1 - accel)


def _keyed(v: np.ndarray, keys: list[tuple[float, float]]) -> np.ndarray:
    """Values at `v` eased (smoothstep) between `keys` [(v, value), ...] with increasing v."""
    out = np.full(np.shape(v), keys[0][1], dtype=np.float64)
    for (v0, a), (v1, b) in zip(keys[:-1], keys[1:]):
        inside = (v > v0) & (v <= v1) if v1 > v0 else np.zeros(np.shape(v), bool)
        out = np.where(inside, a + (b - a) * smoothstep((v - v0) / max(v1 - v0, 1e-9)), out)
    return np.where(v > keys[-1][0], keys[-1][1], out)


def _pitched(pitch: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """Ankle offsets (T, 3) from a flat foot's ankle, in its own (yaw-free) frame, when the foot pitches by
    `pitch` (T,) radians (> 0: heel up) about the sole point `pivot` (3,) given relative to the ankle."""
    c, s = np.cos(pitch), np.sin(pitch)
    rotated = np.stack([np.full_like(pitch, pivot[0]), c * pivot[1] - s * pivot[2], s * pivot[1] + c * pivot[2]], -1)
    return pivot[None] - rotated


def _ankle_over_sole(pitch: np.ndarray, ankle_h: float) -> np.ndarray:
    """Height (T,) of the ankle above the lowest point of a foot pitched by `pitch` (T,) radians (> 0: heel up)."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.maximum(TOE_M * s + ankle_h * c, -HEEL_M * s + ankle_h * c)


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

    def left_of(y: np.ndarray) -> np.ndarray:
        return np.stack([np.cos(y), np.sin(y)], axis=-1)  # the body's +x (its left) in the world

    path_xy_t, yaw = at(sigma)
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
        offset = style.foot_lateral_m * (1 if side == "L" else -1)
        return np.array([*(xy[0] + offset * left_of(y)[0]), floor_z + rig.ankle[side][2]])

    # per foot: its footsteps (arc length along the path) and the swings (lo, hi) between consecutive ones
    footsteps = {"L": [0.0], "R": [0.0]}
    swings: dict[str, list[tuple[float, float]]] = {"L": [], "R": []}
    margin = DOUBLE_SUPPORT * step
    for j in range(1, len(a)):
        side, other = foot_of[j], a[j - 1]
        lo = max(0.0, other - step / 2 + margin) if j < len(a) - 1 else max(0.0, length - step / 2)
        hi = min(length, other + step / 2 - margin) if j < len(a) - 1 else length
        if j == 1:
            lo, hi = 0.0, min(length, step / 2)
        swings[side].append((lo, max(lo, hi)))
        footsteps[side].append(float(a[j]))

    T = len(sigma)
    stride = 2 * step
    heel_pitch, toe_pitch = np.radians(style.heel_strike_deg), np.radians(style.toe_off_deg)
    swing_pitch = np.radians(style.swing_pitch_deg)
    ankles = {s: np.zeros((T, 3)) for s in "LR"}
    foot_yaw = {s: np.zeros(T) for s in "LR"}
    pitch = {s: np.zeros(T) for s in "LR"}
    for side in "LR":
        ankle_h = float(rig.ankle[side][2])
        toe, heel = np.array([0.0, -TOE_M, -ankle_h]), np.array([0.0, HEEL_M, -ankle_h])
        steps_s, sw = footsteps[side], swings[side]
        flat = [foot_world(s, side) for s in steps_s]
        yaws = [float(at(np.array([s]))[1][0]) for s in steps_s]
        # stance k on footstep k, from the landing (end of swing k-1) to the lift-off (start of swing k)
        bounds = [(0.0 if k == 0 else sw[k - 1][1], length if k == len(sw) else sw[k][0]) for k in range(len(steps_s))]
        heel_len = [0.0 if k == 0 else min(HEEL_ROLL * stride, 0.3 * (b - a_)) for k, (a_, b) in enumerate(bounds)]
        toe_len = [0.0 if k == len(sw) else min(TOE_ROLL * stride, 0.6 * (b - a_)) for k, (a_, b) in enumerate(bounds)]
        land = [heel_pitch * h / (HEEL_ROLL * stride) for h in heel_len]  # toes up as the heel lands, per footstep
        leave = [toe_pitch * t / (TOE_ROLL * stride) for t in toe_len]  # heel up as the toe leaves, per footstep

        def offset(k: int, p: np.ndarray, flat=flat, yaws=yaws, heel=heel, toe=toe) -> np.ndarray:
            """Ankle (T, 3) on footstep k, the foot pitched by p (T,): toes up about the heel, heel up about the toe."""
            local = np.where((p < 0)[:, None], _pitched(p, heel), _pitched(p, toe))
            return flat[k] + np.einsum("ij,tj->ti", yaw_matrix(yaws[k]), local)

        for k, (s0, s1) in enumerate(bounds):
            idx = np.flatnonzero((sigma >= s0) & (sigma <= s1))
            if not len(idx):
                continue
            p = np.zeros(len(idx))
            if heel_len[k] > 0:
                p -= land[k] * (1 - smoothstep((sigma[idx] - s0) / heel_len[k]))
            if toe_len[k] > 0:
                p += leave[k] * smoothstep((sigma[idx] - (s1 - toe_len[k])) / toe_len[k])
            ankles[side][idx], foot_yaw[side][idx], pitch[side][idx] = offset(k, p), yaws[k], p
        for k, (lo, hi) in enumerate(sw):
            idx = np.flatnonzero((sigma > lo) & (sigma < hi))
            if not len(idx):
                continue
            u = (sigma[idx] - lo) / (hi - lo)
            v = np.clip((u - LIFT_OFF) / (1 - 2 * LIFT_OFF), 0.0, 1.0)
            start = offset(k, np.array([leave[k]]))[0]  # toe-off pose on footstep k
            end = offset(k + 1, np.array([-land[k + 1]]))[0]  # heel-strike pose on footstep k + 1
            # a short swing (the first step from standing, the last one joining the feet, a shuffle) lifts and
            # pitches the foot less: in proportion to its length, full from 0.9 of a stride
            full = min(1.0, float(np.linalg.norm(end[:2] - start[:2])) / (0.9 * stride))
            p = _keyed(v, [(0.0, leave[k]), (0.25, max(leave[k], full * swing_pitch)), (0.6, 0.0), (1.0, -land[k + 1])])
            e = _travel(v)
            clear = np.where(u < LIFT_OFF, CLEAR_M * smoothstep(u / LIFT_OFF),
                             np.where(u > 1 - LIFT_OFF, CLEAR_M * smoothstep((1 - u) / LIFT_OFF),
                                      CLEAR_M + full * max(style.lift_m - CLEAR_M, 0.0) * np.sin(np.pi * v)))
            ankles[side][idx, :2] = start[:2] + e[:, None] * (end[:2] - start[:2])
            ankles[side][idx, 2] = floor_z + clear + _ankle_over_sole(p, ankle_h)
            foot_yaw[side][idx] = yaws[k] + e * (yaws[k + 1] - yaws[k])
            pitch[side][idx] = p

    # pelvis: lower while walking, highest over the stance foot (sigma = a_j) and lowest in double support,
    # swaying toward the stance foot (left footsteps are the odd j), with the ease of the speed profile
    speed = np.gradient(sigma) * fps
    moving = np.clip(speed / max(style.speed_mps, 1e-6), 0, 1)
    bob = style.bob_m * np.cos(2 * np.pi * sigma / step)
    pelvis_z = floor_z + rig.root[2] - moving * (style.pelvis_drop_m - bob)
    sway = -style.sway_m * np.cos(np.pi * sigma / step) * moving
    pelvis_xy = path_xy_t + sway[:, None] * left_of(yaw)
    root = yaw_matrix(yaw)
    # lower the pelvis where a straight leg would not reach its foot (the back foot late in a stance, at
    # turns): a leg held straight drags its foot and snaps the knee when the target comes back in reach
    drop = np.zeros(T)
    for side in "LR":
        hip0 = np.column_stack([pelvis_xy, pelvis_z]) + np.einsum("tij,j->ti", root, rig.hip[side] - rig.root)
        drop = np.maximum(drop, reach_drop(hip0, ankles[side], REACH * leg_length(rig, side)))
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
        target_local = np.einsum("tji,tj->ti", root, ankles[side] - hip_world)  # into the pelvis frame
        hip, knee, _ = two_bone_ik(rig.knee[side] - rig.hip[side], rig.ankle[side] - rig.knee[side], target_local)
        local[:, index[f"upperleg01.{side}"]] = hip
        local[:, index[f"upperleg02.{side}"]] = np.eye(3)
        local[:, index[f"lowerleg01.{side}"]] = knee
        local[:, index[f"lowerleg02.{side}"]] = np.eye(3)
        # the foot turned to its own yaw and pitched: R_root R_hip R_knee R_foot = Rz(foot_yaw) Rx(pitch)
        world_foot = np.einsum("tij,tjk->tik", yaw_matrix(foot_yaw[side]), rotations_about_x(np.degrees(pitch[side])))
        want = np.einsum("tji,tjk->tik", root, world_foot)
        local[:, index[f"foot.{side}"]] = np.einsum("tji,tjk->tik", hip @ knee, want)
        # arms swing opposite to the leg on the same side
        swing = style.arm_swing_deg * moving * np.sin(phase) * sign  # positive about +x swings back
        upper = local[:, index[f"upperarm01.{side}"]]
        local[:, index[f"upperarm01.{side}"]] = np.einsum("tij,tjk->tik", rotations_about_x(swing), upper)
    return WalkFrames(root=root, transl=transl, local=local)
