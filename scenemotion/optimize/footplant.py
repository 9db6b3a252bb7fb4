"""Planted feet: a footstep schedule along the pelvis's travel and a two-bone leg IK that follows it.

A network that completes motion between anchors averages over gait phases: its feet glide in small
steps (docs/results.md, "Gait"). This pass keeps the synthesized pelvis, trunk and arms and rebuilds
what the legs do wherever the body is on its feet (pelvis high enough, trunk upright, thighs pointing
down — a body on a bed's edge is as high as a standing one):

1. `on_feet_runs`: the stretches of frames whose feet belong on the floor.
2. `schedule_run`: along each stretch, the distance the pelvis travels (turning on the spot counts
   `turn_radius_m` per radian) is cut into steps of Alexander's length for the walking speed. Per foot
   and gait cycle: flat (ankle still on its footprint), roll (heel up about the toes), swing (to the
   next footprint, lifted by `swing_height_m`). Footprints lie beside the pelvis path at mid-flat; the
   first and last of each foot are where the foot already is, so anchors keep their feet; `step_plan`
   times the steps so that setting off and stopping keep the feet as near the pelvis as walking does.
3. `solve_legs`: a body sunk into the floor comes up (`pelvis_lift`), the pelvis drops where a leg could
   not reach its footprint, then per frame and leg the
   knee bends to the hip–ankle distance (law of cosines, in the knee's own plane), the leg turns about
   the hip onto the target and the foot takes its footprint's orientation. Only the hip, knee and ankle
   bones change.

The result says which frames each foot is flat (`stance`), for the optimiser's contact and skate terms.
Numpy, deterministic, no randomness. Kinematics of the rig: H_child = H_parent · L_child and
joint_child = joint_parent + H_parent · (rest_child − rest_parent) (Anny, SMPL-X).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
from scipy import ndimage

from scenemotion.body.base import BodyModel
from scenemotion.config import DEFAULT_FOOT_PLANT, FootPlantConfig
from scenemotion.geometry.floor import FloorMaps
from scenemotion.optimize.losses import GroundHeight, as_ground

GRAVITY = 9.81
SIDES = ("left", "right")
PATH_SIGMA_FRAMES = 4.0  #: the pelvis path is smoothed by this before footprints are laid beside it
DOWN_M = 0.04  #: a foot whose ankle is at most this above its standing height is down on the floor
REACH_FADE = (1.0, 1.05)  #: off the upright frames, a foot fades out between these shares of the leg's reach
UPRIGHT_REACH_FADE = (1.02, 1.1)  #: ... and on them, after the pelvis came down as far as it may
LIFT_STEP_M = 0.015  #: the most a sunk body's lift (`pelvis_lift`) changes from one frame to the next
FOOT_CLEAR_M = 0.01  #: a footprint's sole, ankle and shin points must be this far from the scene ...
FOOTPRINT_SEARCH_M = 0.4  #: ... else it moves to the nearest such point within this
SET_OFF_STEPS = 0.02  #: the body sets off once it has gone this share of a step (the smoothed path creeps before)
SWING_RAMP = 0.2  #: share of a swing over which the foot speeds up (and, at its end, slows down)
REFERENCE_STEP_LEGS = 0.64  #: the step length (leg lengths) at which the pelvis bobs `pelvis_bob_m`


# ---- rig ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LegRig:
    """One leg of a rig: joint indices, bone lengths and the rest foot (ankle to sole and toe)."""

    hip: int
    knee: int
    ankle: int
    thigh_m: float
    shin_m: float
    ankle_height_m: float  #: rest ankle above the lowest sole vertex
    toe: np.ndarray  #: (3,) rest vector from the ankle to the front of the sole, at sole height

    @property
    def length_m(self) -> float:
        return self.thigh_m + self.shin_m


@dataclass(frozen=True)
class Rig:
    """What the pass needs of a body: parents, rest bone offsets, both legs and the standing pelvis height."""

    parents: tuple[int, ...]
    offsets: np.ndarray  #: (J, 3) rest joint minus rest parent joint
    legs: dict[str, LegRig]
    pelvis_height_m: float  #: rest pelvis above the soles

    @property
    def leg_length_m(self) -> float:
        return float(np.mean([leg.length_m for leg in self.legs.values()]))


def leg_rig(body: BodyModel) -> Rig | None:
    """The `Rig` of `body`, or None when its part bones name no hips (the pass then leaves motions alone)."""
    bones = body.part_bones
    names = list(body.joint_names)
    if not bones.left_hip or not bones.right_hip or tuple(body.bone_names) != tuple(body.joint_names[1:]):
        return None
    rest = body.rest_joints.detach().cpu().double().numpy()
    verts = body.rest_vertices.detach().cpu().double().numpy()
    parents = tuple(int(p) for p in body.parents)
    offsets = rest - rest[[max(p, 0) for p in parents]]
    offsets[0] = 0.0
    parts = body.parts
    legs = {}
    for side in SIDES:
        hip, knee = names.index(getattr(bones, f"{side}_hip")), names.index(getattr(bones, f"{side}_knee"))
        ankle = names.index(getattr(bones, f"{side}_foot")[0])
        sole = verts[parts[f"{side}_foot"].cpu().numpy()]
        front = sole[np.argmin(sole[:, 1])]  # the rest body faces −y
        legs[side] = LegRig(hip, knee, ankle, float(np.linalg.norm(rest[knee] - rest[hip])),
                            float(np.linalg.norm(rest[ankle] - rest[knee])), float(rest[ankle, 2] - sole[:, 2].min()),
                            np.array([0.0, front[1] - rest[ankle, 1], sole[:, 2].min() - rest[ankle, 2]]))
    return Rig(parents, offsets, legs, float(rest[0, 2] - verts[:, 2].min()))


# ---- rotations ------------------------------------------------------------------------------------

def sixd_to_rotmat(x: np.ndarray) -> np.ndarray:
    """`(..., 6)` -> `(..., 3, 3)` (Gram–Schmidt, as `body.pose_code.sixd_to_rotmat`)."""
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), 1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    b2 = a2 / np.maximum(np.linalg.norm(a2, axis=-1, keepdims=True), 1e-12)
    return np.stack([b1, b2, np.cross(b1, b2)], -1)


def rotmat_to_6d(r: np.ndarray) -> np.ndarray:
    return np.concatenate([r[..., :, 0], r[..., :, 1]], -1)


def axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations `(N, 3, 3)` about unit axes `(N, 3)` by `angle (N,)` radians (Rodrigues)."""
    k = np.zeros((len(axis), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k = k - k.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def align(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotations `(N, 3, 3)` turning directions `u (N, 3)` onto `v (N, 3)`."""
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(s, (u * v).sum(1))
    axis = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    return axis_angle(axis, np.where(s > 1e-9, angle, 0.0))


def rot_z(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((len(yaw), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
    return out


def rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    out[:, 0, 0], out[:, 1, 1], out[:, 1, 2], out[:, 2, 1], out[:, 2, 2] = 1.0, c, -s, s, c
    return out


def forward(rig: Rig, local: np.ndarray, root: np.ndarray, transl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations `(T, J, 3, 3)` and joint positions `(T, J, 3)` from local bone rotations
    `(T, J − 1, 3, 3)`, root rotations `(T, 3, 3)` and pelvis positions `(T, 3)`."""
    t, j = local.shape[0], len(rig.parents)
    rot = np.empty((t, j, 3, 3))
    pos = np.empty((t, j, 3))
    rot[:, 0], pos[:, 0] = root, transl
    for k in range(1, j):
        p = rig.parents[k]
        rot[:, k] = rot[:, p] @ local[:, k - 1]
        pos[:, k] = pos[:, p] + rot[:, p] @ rig.offsets[k]
    return rot, pos


# ---- where the feet belong on the floor -----------------------------------------------------------

def on_feet_runs(on_feet: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """`[start, stop)` of each run of True in `on_feet (T,)` at least `min_frames` long."""
    labels, n = ndimage.label(on_feet)
    runs = []
    for k in range(1, n + 1):
        idx = np.flatnonzero(labels == k)
        if len(idx) >= min_frames:
            runs.append((int(idx[0]), int(idx[-1]) + 1))
    return runs


def step_length_legs(speed_mps: float, leg_m: float, config: FootPlantConfig) -> float:
    """Step length per leg length at a walking speed (Alexander's relation, clamped)."""
    froude = speed_mps ** 2 / (GRAVITY * leg_m)
    stride = config.stride_coefficient * max(froude, 1e-9) ** config.stride_exponent
    return float(np.clip(stride / 2, config.min_step_legs, config.max_step_legs))


@dataclass
class FootTargets:
    """Per frame and foot: the ankle target, the foot's global rotation, whether it is flat, and the weight
    (0 = leave the frame as synthesized, 1 = follow the target)."""

    ankle: np.ndarray  #: (T, 2, 3)
    foot_rot: np.ndarray  #: (T, 2, 3, 3)
    flat: np.ndarray  #: (T, 2) bool
    weight: np.ndarray  #: (T, 2)
    upright: np.ndarray  #: (T,) bool: frames in which the body may step (and the pelvis may come down)
    bob: np.ndarray  #: (T,) metres added to the pelvis height while stepping


def _ease(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk ease 0 -> 1 (the roll onto the toes)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10 - 15 * u + 6 * u * u)


def _flat_top(u: np.ndarray, ramp: float = SWING_RAMP) -> np.ndarray:
    """0 -> 1 with a trapezoidal speed: up over the first `ramp` of the way, constant, down over the last — a
    swing foot's peak speed 1 / (1 − ramp) of its mean (minimum jerk: 1.875)."""
    u = np.clip(u, 0.0, 1.0)
    top = 1.0 / (1.0 - ramp)
    return np.where(u < ramp, top * u * u / (2 * ramp),
                    np.where(u > 1 - ramp, 1.0 - top * (1 - u) ** 2 / (2 * ramp), top * (u - ramp / 2)))


def _heading(rot: np.ndarray) -> np.ndarray:
    """Yaw of rotations `(..., 3, 3)`: the angle of the rotated x axis (the body's left at rest)."""
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def _left(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw), np.sin(yaw)], -1)


Ground = Callable[[np.ndarray], np.ndarray]  #: ground height (...) under world points (..., 2), numpy
Clearance = Callable[[np.ndarray], np.ndarray]  #: the scene's SDF (N,) at world points (N, 3), numpy


def free_footprint(leg: LegRig, ground: Ground, clearance: Clearance | None, xy: np.ndarray, yaw: float) -> np.ndarray:
    """`xy`, or the nearest point within `FOOTPRINT_SEARCH_M` where a flat foot at `yaw` and its shin are
    clear of the scene (`clearance`: the scene's SDF at world points); `xy` when none is or no clearance is given."""
    if clearance is None:
        return xy
    radii = np.arange(0.0, FOOTPRINT_SEARCH_M + 1e-9, 0.05)
    angles = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    cand = np.concatenate([xy[None], (xy + radii[1:, None, None] * np.stack([np.cos(angles), np.sin(angles)], -1)
                                      [None]).reshape(-1, 2)])
    toe = rot_z(np.array([yaw]))[0][:2, :2] @ leg.toe[:2]
    probes = [(np.zeros(2), h) for h in (0.03, 0.08, 0.3)] + [(toe, 0.03), (-0.25 * toe, 0.03)]
    g = ground(cand)
    pts = np.stack([np.concatenate([cand + off, (g + h)[:, None]], 1) for off, h in probes], 1)  # (K, P, 3)
    ok = clearance(pts.reshape(-1, 3)).reshape(len(cand), -1).min(1) >= FOOT_CLEAR_M
    return cand[int(np.argmax(ok))] if ok.any() else xy


def schedule_run(rig: Rig, ground: Ground, pelvis: np.ndarray, yaw: np.ndarray, upright: np.ndarray,
                 ankle: np.ndarray, foot_yaw: np.ndarray, fps: float, config: FootPlantConfig,
                 clearance: Clearance | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """The targets of one on-feet stretch of n frames: ankle `(n, 2, 3)`, foot rotation `(n, 2, 3, 3)`, flat
    `(n, 2)`, weight `(n, 2)` and the pelvis bob `(n,)` (metres, added to its height).

    `pelvis (n, 3)`, body `yaw (n,)`, `upright (n,)` (frames in which the body may step), the synthesized
    `ankle (n, 2, 3)` positions and `foot_yaw (n, 2)` (feet left, right). A foot is held from the first
    frame it is down on the floor (or the first upright frame) to the last; around that it fades to the
    synthesized motion, which brings it down from a seat or up onto a bed.
    """
    n = len(pelvis)
    frames = np.arange(n, dtype=float)
    xy = ndimage.gaussian_filter1d(pelvis[:, :2], PATH_SIGMA_FRAMES, axis=0, mode="nearest")
    yaw = np.unwrap(yaw)
    # which frames each foot is held: from the first frame it is down on the floor to the last (a foot that
    # never comes down is held over the upright frames)
    height = ankle[:, :, 2] - ground(ankle[:, :, :2]) - np.array([rig.legs[s].ankle_height_m for s in SIDES])
    down = height <= DOWN_M
    if clearance is not None:  # a foot inside furniture (a network's foot through a sofa's front) is not down
        down &= clearance(ankle.reshape(-1, 3)).reshape(n, 2) >= 0.0
    up = np.flatnonzero(upright)
    held: list[tuple[int, int] | None] = []
    for f in range(2):
        d = np.flatnonzero(down[:, f])
        span = d if len(d) else up
        held.append((int(span[0]), int(span[-1])) if len(span) else None)
    # the body steps on upright frames while both feet are held
    both = np.zeros(n, bool)
    if held[0] is not None and held[1] is not None:
        both[max(held[0][0], held[1][0]):min(held[0][1], held[1][1]) + 1] = True
    # nor while the legs stretch or bend faster than walking does: rising from a seat or sitting down, the pelvis
    # travels over feet that stay where they are (steps there swung a foot 15 cm up half way through the rise)
    stretch = ndimage.gaussian_filter1d(pelvis[:, 2] - ankle[:, :, 2].min(1), 2.0, mode="nearest")
    rate = np.abs(np.gradient(stretch) * fps) if n > 1 else np.zeros(n)
    stepping = upright & both & (rate <= config.step_max_stretch_mps)
    if stepping.any():  # nor the few frames' creep where a rise starts or ends
        stepping = ndimage.binary_opening(stepping, np.ones(config.min_frames, bool))
    dist = np.linalg.norm(np.diff(xy, axis=0), axis=1) + config.turn_radius_m * np.abs(np.diff(yaw))
    dist = np.where(stepping[1:] & stepping[:-1], dist, 0.0)
    speed = ndimage.gaussian_filter1d(dist * fps, 5.0, mode="nearest") if len(dist) else dist
    leg = rig.leg_length_m
    step_m = np.array([step_length_legs(v, leg, config) for v in speed]) * leg
    phase = np.concatenate([[0.0], np.cumsum(dist / step_m)])  # in steps: each step is its own length
    start = [ankle[h[0], f] if h else ankle[0, f] for f, h in enumerate(held)]
    end = [ankle[h[1], f] if h else ankle[-1, f] for f, h in enumerate(held)]
    moves = np.array([h is not None and np.linalg.norm(end[f][:2] - start[f][:2]) > config.move_m
                      for f, h in enumerate(held)])
    total = float(phase[-1])
    n_steps = max(int(round(total)), int(moves.sum()))
    if n_steps >= 2 and total > 1e-6:
        # the last step is the leading foot's (the one whose last footprint is further along the way the body
        # last went): the other foot's last footprint lies a step behind, where the pelvis passes it a step
        # earlier; otherwise that foot would land where the pelvis is still a stride away
        n_steps = _with_leading_foot_last(n_steps, total, xy, phase, start, end, first_foot(xy, phase, start, moves,
                                                                                            n_steps))
    if n_steps and total > 1e-6:
        phase *= n_steps / total
    elif n_steps:  # the feet move but the pelvis does not: the steps spread over the frames both are held
        phase = np.cumsum(np.concatenate([[0.0], (both[1:] & both[:-1]).astype(float)]))
        phase *= n_steps / max(float(phase[-1]), 1.0)

    still_until = float(max(int(np.searchsorted(phase, SET_OFF_STEPS)) - 1, 0))  # the body sets off after this frame

    # past the end of the travel a step's phase runs on at the pace of the last step, into the frames where
    # the body stands (a stop's closing step)
    moving = np.flatnonzero(np.diff(phase) > 0)
    stop_frame = float(moving[-1] + 1) if len(moving) else float(n - 1)
    end_pace = stop_frame - float(np.interp(max(float(phase[-1]) - 1.0, 0.0), phase, frames)) if len(moving) else 1.0

    def frame_at(p: float) -> float:
        if p <= 0:
            return still_until
        if p > phase[-1]:
            return min(stop_frame + (p - float(phase[-1])) * max(end_pace, 1.0), float(n - 1))
        return float(np.interp(p, phase, frames))

    def pelvis_at(p: float) -> tuple[np.ndarray, float]:
        f = int(round(frame_at(min(max(p, 0.0), float(phase[-1])))))
        return xy[min(f, n - 1)], float(yaw[min(f, n - 1)])

    first = first_foot(xy, phase, start, moves, n_steps)
    steps = step_plan([(first + i) % 2 for i in range(n_steps)], xy, phase, end, config)
    out_ankle = ankle.copy()
    out_rot = np.repeat(np.eye(3)[None, None], n, 0).repeat(2, 1)
    flat = np.zeros((n, 2), bool)
    weight = np.zeros((n, 2))
    pitch_max = np.radians(config.toe_off_deg)
    for f, side in enumerate(SIDES):
        if held[f] is None:
            continue
        foot = rig.legs[side]
        prints = [(start[f][:2], float(foot_yaw[held[f][0], f]))]
        events = []  # (roll start, swing start, landing) in frames, per step of this foot
        for g, lift, land, to_end in steps:
            if g != f:
                continue
            events.append((frame_at(lift - 2 * config.roll_share), frame_at(lift), frame_at(land)))
            if to_end:
                prints.append((end[f][:2], float(foot_yaw[held[f][1], f])))
            else:
                p_xy, p_yaw = pelvis_at(land + config.flat_share)
                side_sign = 1.0 if side == "left" else -1.0
                prints.append((p_xy + side_sign * 0.5 * config.step_width_m * _left(np.array(p_yaw)), p_yaw))
        yaws = np.unwrap([p[1] for p in prints])
        xy_p = np.array([free_footprint(foot, ground, clearance, np.asarray(p[0], float), p[1]) for p in prints])
        flat_ankle = np.concatenate([xy_p, (ground(xy_p) + foot.ankle_height_m)[:, None]], 1)
        flat_rot = rot_z(yaws)
        toe_world = flat_ankle + np.einsum("kij,j->ki", flat_rot, foot.toe)
        k = np.zeros(n, int)  # footprint per frame, phase within it (0 flat, 1 roll, 2 swing) and progress u
        kind = np.zeros(n, int)
        u = np.zeros(n)
        for j, (r0, s0, l0) in enumerate(events):
            k[frames >= l0] = j + 1
            rolling = (frames >= r0) & (frames < s0)
            swinging = (frames >= s0) & (frames < l0)
            kind[rolling], kind[swinging] = 1, 2
            u[rolling] = (frames[rolling] - r0) / max(s0 - r0, 1e-6)
            u[swinging] = (frames[swinging] - s0) / max(l0 - s0, 1e-6)
            k[rolling | swinging] = j
        nxt = np.minimum(k + 1, len(prints) - 1)
        e = _ease(u)
        rolled = pitch_max * np.where(kind == 1, e, np.where(kind == 2, 1 - e, 0.0))
        # rolling: the foot turns about its toes; swinging: from the toe-off pose to the next footprint
        roll_rot = flat_rot[k] @ rot_x(np.where(kind == 1, rolled, pitch_max))
        roll_ankle = toe_world[k] - np.einsum("tij,j->ti", roll_rot, foot.toe)
        travel = _flat_top(u)
        swing_ankle = (1 - travel)[:, None] * roll_ankle + travel[:, None] * flat_ankle[nxt]
        swing_ankle[:, 2] += config.swing_height_m * np.sin(np.pi * u)
        swing_rot = rot_z((1 - e) * yaws[k] + e * yaws[nxt]) @ rot_x(rolled)
        out_ankle[:, f] = np.where((kind == 0)[:, None], flat_ankle[k], np.where((kind == 1)[:, None], roll_ankle,
                                                                                 swing_ankle))
        out_rot[:, f] = np.where((kind == 0)[:, None, None], flat_rot[k],
                                 np.where((kind == 1)[:, None, None], roll_rot, swing_rot))
        lo, hi = held[f]
        flat[lo:hi + 1, f] = kind[lo:hi + 1] == 0
        weight[:, f] = _window(n, lo, hi, config.blend_frames)
    # the pelvis rises over each stance leg and falls at double support (centred a step's lead before each
    # whole phase), as far as the step is long
    window = ndimage.gaussian_filter1d(stepping.astype(float), 3.0, mode="nearest")
    bob = -0.5 * config.pelvis_bob_m * np.cos(2 * np.pi * (phase + step_lead(config))) * window \
        * np.concatenate([step_m[:1], step_m]) / (REFERENCE_STEP_LEGS * leg)
    return out_ankle, out_rot, flat, weight, bob


def step_lead(config: FootPlantConfig) -> float:
    """How far (in steps) every step is led: the foot left standing at the start leaves as far behind the
    pelvis as in steady walking (`step_plan`)."""
    return max(config.flat_share + config.swing_share - 0.5, 0.0)


def step_plan(feet: list[int], xy: np.ndarray, phase: np.ndarray, end: list[np.ndarray],
              config: FootPlantConfig) -> list[tuple[int, float, float, bool]]:
    """The steps of a stretch as (foot, lift phase, landing phase, lands on the foot's end footprint), phases
    in steps of the pelvis's travel, in order.

    Steady walking: a foot lands `flat_share` of a step ahead of the pelvis (mid-flat) and leaves
    1 − `flat_share` behind it. Every step is led by `flat_share + swing_share − 0.5` of a step, so the foot
    left standing at the start leaves no further behind than that (without the lead a whole step further:
    the pelvis came down up to 15 cm to reach it). A foot's last step lands on its end footprint (beside
    the pelvis where the body stops) only if the pelvis is then at most `flat_share` of a step from it;
    else that step lands as any other and the foot closes up after the other's last landing, into the
    frames the body stands (it landed up to 0.7 m ahead of the pelvis: the pelvis came down 10–15 cm)."""
    lead = step_lead(config)
    plan = []
    for i, f in enumerate(feet):
        lift = i + 0.5 - lead - config.swing_share
        plan.append([f, lift, lift + 2.0 * config.swing_share, False])
    closing = []
    for f in (0, 1):
        mine = [k for k, st in enumerate(plan) if st[0] == f]
        if not mine:
            continue
        last = plan[mine[-1]]
        arrive = float(phase[int(np.argmin(np.linalg.norm(xy - end[f][:2], axis=1)))])
        if last[2] >= arrive - config.flat_share - 1e-9:
            last[3] = True
        else:
            closing.append(f)
    for f in closing:  # after every other step, in the order of the feet's last steps
        lift = max(st[2] for st in plan)
        plan.append([f, lift, lift + 2.0 * config.swing_share, True])
    return [(int(f), float(a), float(b), bool(e)) for f, a, b, e in plan]


def _travel_direction(xy: np.ndarray, phase: np.ndarray, at_start: bool) -> np.ndarray:
    """The unit direction (2,) the pelvis `xy (n, 2)` travels over the first (or last) half step of `phase`."""
    moving = np.flatnonzero(np.diff(phase) > 0)
    if not len(moving):
        return np.zeros(2)
    if at_start:
        a = int(moving[0])
        b = int(np.searchsorted(phase, phase[a] + 0.5))
    else:
        b = int(moving[-1]) + 1
        a = int(np.searchsorted(phase, phase[b] - 0.5))
    d = xy[min(b, len(xy) - 1)] - xy[min(a, len(xy) - 1)]
    norm = float(np.linalg.norm(d))
    return d / norm if norm > 1e-6 else np.zeros(2)


def first_foot(xy: np.ndarray, phase: np.ndarray, start: list[np.ndarray], moves: np.ndarray, n_steps: int) -> int:
    """The foot (0 left, 1 right) that steps first: the one further back along the way the body sets off
    (for a single step, the one that moves)."""
    if n_steps == 1 and moves.any():
        return int(np.flatnonzero(moves)[0])
    d = _travel_direction(xy, phase, True)
    return int(np.argmin([float(p[:2] @ d) for p in start])) if d.any() else 0


def _with_leading_foot_last(n_steps: int, total: float, xy: np.ndarray, phase: np.ndarray, start: list[np.ndarray],
                            end: list[np.ndarray], first: int) -> int:
    """`n_steps`, or the step count next to `total` of the other parity, so that the last step is the leading foot's."""
    d = _travel_direction(xy, phase, False)
    if not d.any():
        return n_steps
    leading = int(np.argmax([float(p[:2] @ d) for p in end]))
    if (first + n_steps - 1) % 2 == leading:
        return n_steps
    return n_steps + 1 if total >= n_steps or n_steps <= 2 else n_steps - 1


def _window(n: int, lo: int, hi: int, fade: int) -> np.ndarray:
    """`(n,)` 1 on frames lo..hi, falling linearly to 0 over `fade` frames on either side."""
    frames = np.arange(n)
    gap = np.maximum(lo - frames, frames - hi).clip(min=0)
    return np.clip(1.0 - gap / (fade + 1), 0.0, 1.0)


def foot_targets(rig: Rig, ground: Ground, rot: np.ndarray, pos: np.ndarray, fps: float,
                 config: FootPlantConfig, clearance: Clearance | None = None) -> FootTargets:
    """The targets of a whole motion from its global rotations and joints (`forward`); footprints inside the
    scene move to the nearest clear floor (`free_footprint`)."""
    t = len(pos)
    ankles = np.stack([pos[:, rig.legs[s].ankle] for s in SIDES], 1)
    targets = FootTargets(ankles.copy(), np.stack([rot[:, rig.legs[s].ankle] for s in SIDES], 1),
                          np.zeros((t, 2), bool), np.zeros((t, 2)), np.zeros(t, bool), np.zeros(t))
    height = (pos[:, 0, 2] - ground(pos[:, 0, :2])) / rig.pelvis_height_m
    tilt = np.degrees(np.arccos(np.clip(rot[:, 0, 2, 2], -1.0, 1.0)))
    # a seated body's thighs are near level: on a bed's edge its pelvis is as high as a standing one's
    thigh = np.stack([pos[:, rig.legs[s].knee] - pos[:, rig.legs[s].hip] for s in SIDES], 1)  # (T, 2, 3)
    thigh_deg = np.degrees(np.arccos(np.clip(-thigh[..., 2] / np.linalg.norm(thigh, axis=-1), -1.0, 1.0))).mean(1)
    on_feet = (height >= config.on_feet_ratio) & (tilt < config.max_tilt_deg) & (thigh_deg < config.max_thigh_deg)
    targets.upright[:] = on_feet & (height >= config.upright_ratio)
    foot_yaw = np.stack([_heading(rot[:, rig.legs[s].ankle]) for s in SIDES], 1)
    for a, b in on_feet_runs(on_feet, config.min_frames):
        sl = slice(a, b)
        targets.ankle[sl], targets.foot_rot[sl], targets.flat[sl], w, targets.bob[sl] = schedule_run(
            rig, ground, pos[sl, 0], _heading(rot[sl, 0]), targets.upright[sl], ankles[sl], foot_yaw[sl], fps, config,
            clearance)
        # a stretch that starts or ends mid-motion fades in and out
        run = _window(b - a, 0 if a == 0 else config.blend_frames + 1, b - a - 1 if b == t else
                      b - a - 2 - config.blend_frames, config.blend_frames)
        targets.weight[sl] = np.minimum(w, run[:, None])
    targets.flat &= targets.weight >= 1.0
    return targets


# ---- leg IK ---------------------------------------------------------------------------------------

def pelvis_drop(rig: Rig, hips: np.ndarray, ankle: np.ndarray, weight: np.ndarray, max_drop_m: float = 0.15,
                reach: float = 0.99) -> np.ndarray:
    """`(T,)` how far the pelvis must come down so that both hips `(T, 2, 3)` reach their ankle targets
    `(T, 2, 3)` where `weight (T, 2)` holds them, smoothed in time (a held maximum, then a Gaussian) so the
    body sinks and rises rather than jerks."""
    need = np.zeros(len(hips))
    for f, side in enumerate(SIDES):
        r = reach * rig.legs[side].length_m
        d = ankle[:, f] - hips[:, f]
        horizontal = np.linalg.norm(d[:, :2], axis=1)
        fits = np.sqrt(np.maximum(r ** 2 - horizontal ** 2, 0.0))
        need = np.maximum(need, weight[:, f] * np.clip(np.where(horizontal < r, -d[:, 2] - fits, max_drop_m),
                                                       0.0, max_drop_m))
    held = ndimage.maximum_filter1d(need, 5, mode="nearest")
    return ndimage.gaussian_filter1d(held, 2.0, mode="nearest")


def pelvis_lift(rig: Rig, pos: np.ndarray, targets: FootTargets, max_lift_m: float = 0.15) -> np.ndarray:
    """`(T,)` how far the pelvis must come up so that no foot flat on its footprint has its synthesized ankle
    `pos (T, J, 3)` below the footprint's: the synthesized legs are kept and the sunk body raised. (A body
    rising from a seat or walking with its feet 5–18 cm into the floor had its knees bent 20–40° more to
    reach the floor; the corpus' knees are as straight as the synthesized ones.) It changes by at most
    `LIFT_STEP_M` a frame (a cone around each frame's need, then a Gaussian)."""
    need = np.zeros(len(pos))
    for f, side in enumerate(SIDES):
        below = targets.ankle[:, f, 2] - pos[:, rig.legs[side].ankle, 2]
        need = np.maximum(need, np.where(targets.flat[:, f], np.clip(below, 0.0, max_lift_m), 0.0))
    # the body comes up (and goes down) at most LIFT_STEP_M a frame, starting early enough to be up in time
    for t in range(1, len(need)):
        need[t] = max(need[t], need[t - 1] - LIFT_STEP_M)
    for t in range(len(need) - 2, -1, -1):
        need[t] = max(need[t], need[t + 1] - LIFT_STEP_M)
    return ndimage.gaussian_filter1d(need, 2.0, mode="nearest")


def reach_weight(rig: Rig, hips: np.ndarray, targets: FootTargets) -> np.ndarray:
    """`(T, 2)` the targets' weight, faded off the upright frames where a target is out of the leg's reach
    (a body sitting down onto a bed lifts its feet: the synthesized motion takes them)."""
    lo = np.where(targets.upright, UPRIGHT_REACH_FADE[0], REACH_FADE[0])
    hi = np.where(targets.upright, UPRIGHT_REACH_FADE[1], REACH_FADE[1])
    out = targets.weight.copy()
    for f, side in enumerate(SIDES):
        r = np.linalg.norm(targets.ankle[:, f] - hips[:, f], axis=1) / rig.legs[side].length_m
        fade = np.clip((hi - r) / (hi - lo), 0.0, 1.0)
        fade = ndimage.gaussian_filter1d(ndimage.minimum_filter1d(fade, 7, mode="nearest"), 2.0, mode="nearest")
        out[:, f] *= fade
    return out


def solve_legs(rig: Rig, local: np.ndarray, rot: np.ndarray, pos: np.ndarray, targets: FootTargets,
               weight: np.ndarray) -> np.ndarray:
    """New local rotations `(T, J − 1, 3, 3)`: per leg, knee bend, leg turn about the hip and foot orientation
    that put the ankle on its target, blended by `weight (T, 2)`. `rot`, `pos` from `forward` (after any
    pelvis drop)."""
    local = local.copy()
    for f, side in enumerate(SIDES):
        leg = rig.legs[side]
        w = weight[:, f]
        keep = w > 0
        if not keep.any():
            continue
        hip, knee, ankle = pos[:, leg.hip], pos[:, leg.knee], pos[:, leg.ankle]
        goal = ankle + w[:, None] * (targets.ankle[:, f] - ankle)
        thigh, shin = knee - hip, ankle - knee
        a, b = np.linalg.norm(thigh, axis=1), np.linalg.norm(shin, axis=1)
        normal = np.cross(thigh, shin)
        lateral = rot[:, leg.hip, :, 0]  # the thigh's x axis: the knee's hinge at rest
        straight = np.linalg.norm(normal, axis=1) < 1e-4 * a * b
        normal = np.where(straight[:, None], lateral, normal)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        bend = np.arctan2(np.linalg.norm(np.cross(thigh, shin), axis=1), (thigh * shin).sum(1))
        backwards = (normal * lateral).sum(1) < 0  # a hyperextended knee: measure the bend the other way
        normal = np.where(backwards[:, None], -normal, normal)
        bend = np.where(backwards, -bend, bend)
        d = np.clip(np.linalg.norm(goal - hip, axis=1), np.abs(a - b) + 1e-4, a + b - 1e-4)
        wanted = np.arccos(np.clip((d ** 2 - a ** 2 - b ** 2) / (2 * a * b), -1.0, 1.0))
        q_knee = axis_angle(normal, wanted - bend)
        new_ankle = knee + np.einsum("tij,tj->ti", q_knee, shin)
        q_hip = align(new_ankle - hip, goal - hip)
        parent_knee = rot[:, rig.parents[leg.knee]]
        parent_hip = rot[:, rig.parents[leg.hip]]
        new_knee_local = parent_knee.transpose(0, 2, 1) @ q_knee @ parent_knee @ local[:, leg.knee - 1]
        new_hip_local = parent_hip.transpose(0, 2, 1) @ q_hip @ parent_hip @ local[:, leg.hip - 1]
        # the ankle's parent after both turns, then the foot's target orientation blended by the weight
        ankle_parent = q_hip @ q_knee @ rot[:, rig.parents[leg.ankle]]
        foot_now = q_hip @ q_knee @ rot[:, leg.ankle]
        foot_goal = _blend_rot(foot_now, targets.foot_rot[:, f], w)
        new_foot_local = ankle_parent.transpose(0, 2, 1) @ foot_goal
        for joint, value in ((leg.knee, new_knee_local), (leg.hip, new_hip_local), (leg.ankle, new_foot_local)):
            local[keep, joint - 1] = value[keep]
    return local


def _blend_rot(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations from `a` towards `b` by `w` (T,) along the shortest arc."""
    rel = a.transpose(0, 2, 1) @ b
    angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], 1)
    norm = np.linalg.norm(axis, axis=1)
    axis = np.where(norm[:, None] > 1e-9, axis / np.maximum(norm, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    return a @ axis_angle(axis, np.where(norm > 1e-9, angle, 0.0) * w)


# ---- the pass -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantedMotion:
    """A motion after the pass, float32 `(T, ...)` as the input, and `stance (T, 2)`: feet flat on their footprints."""

    pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    stance: np.ndarray
    targets: FootTargets | None


def plant_feet(body: BodyModel, ground: GroundHeight | FloorMaps | float, pose: np.ndarray, global_orient: np.ndarray,
               transl: np.ndarray, fps: float, config: FootPlantConfig = DEFAULT_FOOT_PLANT,
               targets: FootTargets | None = None, clearance: Clearance | None = None,
               anchor_frames: Any = ()) -> PlantedMotion:
    """The pass over one motion `(T, ...)` (module docstring). `targets`: reuse a schedule (the second pass
    after the optimiser holds the same footprints); by default one is made from this motion. The frames
    `anchor_frames` keep their input exactly (an interaction anchor is where Stage 1 put it); the pelvis bob
    and drop and the rebuilt legs fade out towards them over `ANCHOR_FADE_FRAMES`."""
    pose = np.asarray(pose, np.float64)
    orient = np.asarray(global_orient, np.float64)
    transl = np.asarray(transl, np.float64).copy()
    t = len(pose)
    rig = leg_rig(body)
    if rig is None or not config.enabled or t < config.min_frames:
        return PlantedMotion(pose.astype(np.float32), orient.astype(np.float32), transl.astype(np.float32),
                             np.zeros((t, 2), bool), None)
    lookup = as_ground(ground)

    def ground_np(xy: np.ndarray) -> np.ndarray:
        return lookup(torch.as_tensor(np.asarray(xy), dtype=torch.float64)).double().numpy()

    local = sixd_to_rotmat(pose.reshape(t, -1, 6))
    root = sixd_to_rotmat(orient)
    rot, pos = forward(rig, local, root, transl)
    if targets is None:
        targets = foot_targets(rig, ground_np, rot, pos, fps, config, clearance)
    free = 1.0 - anchor_pin(t, anchor_frames)  # 0 at the anchor frames
    bob = targets.bob * free
    lift = pelvis_lift(rig, pos, targets) * free if config.lift_sunk_body else np.zeros(t)
    pos = pos.copy()
    pos[..., 2] += (bob + lift)[:, None]
    hips = np.stack([pos[:, rig.legs[s].hip] for s in SIDES], 1)
    # the pelvis comes down for the targets it can then reach; a target out of reach even so fades out, and
    # the drop is taken again without it
    weight = targets.weight
    for _ in range(2):
        drop = pelvis_drop(rig, hips, targets.ankle, weight * targets.upright[:, None]) * free
        lowered = hips.copy()
        lowered[..., 2] -= drop[:, None]
        weight = reach_weight(rig, lowered, targets)
    transl[:, 2] += bob + lift - drop
    pos[..., 2] -= drop[:, None]
    reach = np.stack([np.linalg.norm(targets.ankle[:, f] - pos[:, rig.legs[s].ankle], axis=-1)
                      for f, s in enumerate(SIDES)], 1)
    weight = rate_limited(weight, reach, WEIGHT_STEP_M)
    solved = solve_legs(rig, local, rot, pos, targets, weight)
    # towards an anchor frame the rebuilt legs fade back into the input's (exact at the anchor): a leg solved
    # next to an anchor kept exactly would otherwise jump in one frame (up to 0.3 m at a sit anchor's knee)
    pin = 1.0 - free
    for j in sorted({getattr(rig.legs[s], b) - 1 for s in SIDES for b in ("hip", "knee", "ankle")}):  # the leg bones
        solved[:, j] = _blend_rot(solved[:, j], local[:, j], pin)
    solved[pin >= 1.0] = local[pin >= 1.0]
    return PlantedMotion(rotmat_to_6d(solved).reshape(t, -1).astype(np.float32), orient.astype(np.float32),
                         transl.astype(np.float32), targets.flat & (weight >= 1.0), targets)


#: where a target's weight changes, the ankle it pulls moves at most this much further per frame
WEIGHT_STEP_M = 0.04


def rate_limited(weight: np.ndarray, reach_m: np.ndarray, step_m: float) -> np.ndarray:
    """`weight (T, F)` lowered where needed so that from one frame to the next it changes by at most
    `step_m` / `reach_m (T, F)` (the distance from the input's ankle to its target): a target far from the
    foot fades in and out over more frames, so the fade moves the foot at most `step_m` per frame on top of
    the input's own motion. Never raised."""
    delta = step_m / np.maximum(reach_m, 1e-6)
    out = np.array(weight, np.float64, copy=True)
    for t in range(1, len(out)):  # rises, then (backwards) falls
        out[t] = np.minimum(out[t], out[t - 1] + delta[t])
    for t in range(len(out) - 2, -1, -1):
        out[t] = np.minimum(out[t], out[t + 1] + delta[t])
    return out


#: frames over which the pelvis bob and drop and the rebuilt legs fade out towards an anchor frame
ANCHOR_FADE_FRAMES = 8


def anchor_pin(n_frames: int, anchor_frames: Any, fade: int = ANCHOR_FADE_FRAMES) -> np.ndarray:
    """`(T,)` 1 at the anchor frames, falling linearly to 0 over `fade` frames on either side (`fade` 0: 1 at
    the anchor frames only)."""
    frames = np.asarray(anchor_frames, np.int64).reshape(-1)
    if not len(frames):
        return np.zeros(n_frames)
    gap = np.abs(np.arange(n_frames)[:, None] - frames[None]).min(1)
    if fade <= 0:
        return (gap == 0).astype(np.float64)
    return np.clip(1.0 - gap / fade, 0.0, 1.0)
