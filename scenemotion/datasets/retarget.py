"""Retarget CMU motion capture (cgspeed BVH conversion) onto our body's rig, for the mocap part of the corpus.

Input: a `BVHClip` with the CMU skeleton (Hips, LHipJoint, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase,
..., LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, ...;
y up, the actor facing +z in the rest pose, units of the CMU ASF files: 1 unit = 1/0.45 inch).
Output: `(local (T, 37, 3, 3), root (T, 3, 3), transl (T, 3))` in our pose convention on Anny's
`anny-notoes-nohands` rig (`scenemotion.body.pose_code`: rotations relative to the parent in the rest
pose's world-aligned axes; z up, metres, facing −Y), at the clip's frame rate.

How: the conversion's first frame, a T-pose reference, is dropped (`drop_reference_frame`) and the
clip resampled to 30 fps (`bvh.resample`). Axes: `C` maps the file's (x, y, z) to ours (x, −z, y).
Each of our bones is driven by one CMU joint; the correspondence follows Anny's own `cmu_mb` rig,
which places the CMU bones on the same MakeHuman joints as ours (e.g. CMU LeftArm spans
upperarm01.L..lowerarm01.L, LeftShoulder clavicle.L..upperarm01.L, LowerBack spine04..spine02,
Neck1 neck02..head).
A bone's world rotation from our rest pose is `H = C W C^T A`, with `W` the CMU joint's world rotation
from the BVH rest pose and `A` a fixed alignment of the two rest poses:
- limbs (thighs, shins, feet, upper arms, forearms, hands): the BVH rest is a wide-legged T-pose and
  ours an A-pose with bent elbows, so `A` is the minimal rotation taking our rest bone direction onto the
  CMU rest bone direction. Our limb then points exactly along the CMU limb, with the CMU twist.
- torso (pelvis, spine, clavicles, neck, head): both rests stand upright with the same posture and the
  skeletons only place their joints differently (CMU's spine is short, its clavicles rise), so `A = I`:
  the CMU rotation is copied, which keeps our spine's shape instead of bending it to CMU's joint layout.
Local rotations follow as `H_parent^T H`. The root is placed so that our hip centre follows CMU's, in
metres scaled by the ratio of the leg lengths (so strides fit our legs), and the whole clip is lifted so
that its feet stand on z = 0 (the 2nd percentile over the clip of the lowest sole vertex at 0).

`RetargetResult` reports how well our joints follow CMU's: both skeletons' joints relative to their hip
centre, divided by each one's standing height and multiplied by ours, compared per corresponding joint
(`error_m`). Most of it is the difference in proportions (CMU's actor has long legs and a short
torso): `error_rest_m` is the same measure for the rest pose with our limbs along CMU's, what the
proportions cost in that pose. `motion_error_m` removes the constant part (offsets in the pelvis frame
minus their clip mean). On the two Debian clips (01_01, 01_03): error 11.8 / 10.7 cm (proportions in
the rest pose: 11.9 cm), motion error 1.4 / 3.2 cm; our rest pose moved along the same root path
scores 16.1 / 23.1 cm and 8.9 / 18.4 cm. Limb directions are exact (< 1e-3 degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from scenemotion.body.base import BodyModel
from scenemotion.datasets.bvh import CORPUS_FPS, BVHClip, resample
from scenemotion.errors import MotionFileError

#: metres per unit of the CMU ASF/AMC data and of its cgspeed BVH conversion (ASF "length 0.45":
#: 1 unit = 1/0.45 inch). Verified on the shipped clips: in their T-pose reference frame the actor's
#: head top is 27.2 units = 1.54 m above the file's floor (y = 0, where the toes touch) and the hip
#: joints 0.91 m; in inches the actor would be 0.69 m tall, in centimetres 0.27 m. (The retargeting
#: itself is scale-free: positions are rescaled by the leg lengths.)
CMU_UNIT_M = 0.0254 / 0.45

#: the file's axes (y up, actor facing +z, left +x) -> ours (z up, facing −Y, left +x)
CMU_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: our foot's rest direction, ankle -> ball of the foot (joint-l-ankle -> joint-l-toe-3-1 of Anny's
#: MakeHuman default rig, z up, facing −Y); our rig has no toe joint to measure it from
FOOT_REST_DIRECTION_L = np.array([0.0140, -0.1306, -0.0443])

#: CMU joints that every clip must have
CMU_REQUIRED = ("Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg",
                "RightLeg", "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
                "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm",
                "RightHand")

#: our joint -> CMU joint at the same place, for the retargeting error (hips, knees, ankles, shoulders,
#: elbows, wrists, upper neck, head)
ERROR_JOINTS: dict[str, str] = {
    "upperleg01.L": "LeftUpLeg", "lowerleg01.L": "LeftLeg", "foot.L": "LeftFoot",
    "upperleg01.R": "RightUpLeg", "lowerleg01.R": "RightLeg", "foot.R": "RightFoot",
    "upperarm01.L": "LeftArm", "lowerarm01.L": "LeftForeArm", "wrist.L": "LeftHand",
    "upperarm01.R": "RightArm", "lowerarm01.R": "RightForeArm", "wrist.R": "RightHand",
    "neck03": "Neck1", "head": "Head",
}


@dataclass(frozen=True)
class BoneDrive:
    """Which CMU joint drives one of our bones, and how the rests align.

    `align` is None to copy the CMU rotation (`A = I`), else `((our_from, our_to), (cmu_from, cmu_to))`:
    `A` takes our rest direction `our_to − our_from` onto CMU's `cmu_to − cmu_from`. `our_to` may be
    "FOOT" for the foot's rest direction constant.
    """

    cmu: str
    align: tuple[tuple[str, str], tuple[str, str]] | None = None


def _side(table: dict[str, BoneDrive], side: str) -> dict[str, BoneDrive]:
    cmu_side = {"L": "Left", "R": "Right"}[side]
    out = {}
    for bone, drive in table.items():
        def our(n: str) -> str:
            return n if n == "FOOT" else f"{n}.{side}"

        def cmu(n: str) -> str:
            return n.replace("Left", cmu_side).replace("LHip", f"{side}Hip")

        align = None if drive.align is None else ((our(drive.align[0][0]), our(drive.align[0][1])),
                                                  (cmu(drive.align[1][0]), cmu(drive.align[1][1])))
        out[f"{bone}.{side}"] = BoneDrive(cmu(drive.cmu), align)
    return out


_LIMB = {
    "pelvis": BoneDrive("LHipJoint"),
    "upperleg01": BoneDrive("LeftUpLeg", (("upperleg01", "lowerleg01"), ("LeftUpLeg", "LeftLeg"))),
    "upperleg02": BoneDrive("LeftUpLeg", (("upperleg01", "lowerleg01"), ("LeftUpLeg", "LeftLeg"))),
    "lowerleg01": BoneDrive("LeftLeg", (("lowerleg01", "foot"), ("LeftLeg", "LeftFoot"))),
    "lowerleg02": BoneDrive("LeftLeg", (("lowerleg01", "foot"), ("LeftLeg", "LeftFoot"))),
    "foot": BoneDrive("LeftFoot", (("foot", "FOOT"), ("LeftFoot", "LeftToeBase"))),
    "clavicle": BoneDrive("LeftShoulder"),
    "shoulder01": BoneDrive("LeftShoulder"),
    "upperarm01": BoneDrive("LeftArm", (("upperarm01", "lowerarm01"), ("LeftArm", "LeftForeArm"))),
    "upperarm02": BoneDrive("LeftArm", (("upperarm01", "lowerarm01"), ("LeftArm", "LeftForeArm"))),
    "lowerarm01": BoneDrive("LeftForeArm", (("lowerarm01", "wrist"), ("LeftForeArm", "LeftHand"))),
    "lowerarm02": BoneDrive("LeftForeArm", (("lowerarm01", "wrist"), ("LeftForeArm", "LeftHand"))),
    "wrist": BoneDrive("LeftHand", (("lowerarm01", "wrist"), ("LeftForeArm", "LeftHand"))),
}

#: our bone -> its CMU driver (`root` is driven by Hips)
BONE_DRIVES: dict[str, BoneDrive] = {
    "root": BoneDrive("Hips"),
    **_side(_LIMB, "L"), **_side(_LIMB, "R"),
    # as in cmu_mb: Hips spans pelvis..spine04, LowerBack spine04..spine02, Spine spine02..spine01
    "spine05": BoneDrive("Hips"), "spine04": BoneDrive("LowerBack"), "spine03": BoneDrive("LowerBack"),
    "spine02": BoneDrive("Spine"), "spine01": BoneDrive("Spine1"),
    "neck01": BoneDrive("Neck"), "neck02": BoneDrive("Neck1"), "neck03": BoneDrive("Neck1"),
    "head": BoneDrive("Head"), "eye.L": BoneDrive("Head"), "eye.R": BoneDrive("Head"),
}

FLOOR_PERCENTILE = 2.0  #: the clip's floor: this percentile of the per-frame lowest sole vertex


@dataclass(frozen=True)
class RetargetResult:
    """A retargeted clip and how well it follows the source.

    `local (T, N, 3, 3)` in `bone_names` order, `root (T, 3, 3)`, `transl (T, 3)` metres, `joints (T, J, 3)`
    our joints' world positions, at `fps`. `error_m`: mean normalised joint distance (see the module
    docstring) over frames and `ERROR_JOINTS`, in metres of our body; `error_rest_m`: the same for the
    rest pose with our limbs along CMU's rest limbs, what the proportions alone cost in that pose;
    `motion_error_m`: the same offsets expressed in the pelvis frame, minus their clip mean (the constant
    proportion part), i.e. how far our joints' motion strays from CMU's; `per_joint_error_m`;
    `direction_error_deg`: mean angle between our limb segments and CMU's (≈ 0).
    `source_height_m` (CMU rest skeleton, toe tip to head top, at `CMU_UNIT_M`), `leg_scale` (our leg
    length / CMU's), `floor_shift_m` (the lift that stood the clip on z = 0), `lowest_sole_z (T,)` (our
    lowest sole vertex per frame, after the lift).
    """

    local: np.ndarray
    root: np.ndarray
    transl: np.ndarray
    joints: np.ndarray
    fps: float
    error_m: float
    error_rest_m: float
    motion_error_m: float
    per_joint_error_m: dict[str, float]
    direction_error_deg: float
    source_height_m: float
    leg_scale: float
    floor_shift_m: float
    lowest_sole_z: np.ndarray


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of least angle taking direction `a` onto direction `b` (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:  # opposite: half turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def check_cmu_skeleton(clip: BVHClip) -> None:
    """Raise `MotionFileError` unless the clip has the CMU joints this retargeting reads."""
    missing = [n for n in CMU_REQUIRED if n not in clip.joint_names]
    if missing:
        raise MotionFileError(clip.source, f"is not a CMU-skeleton BVH (lacks {', '.join(missing[:5])})",
                              "retarget only clips of the cgspeed CMU BVH conversion, or write a joint map for "
                              "this skeleton")


def drop_reference_frame(clip: BVHClip) -> BVHClip:
    """The clip without its first frame when that is the cgspeed conversion's T-pose reference frame.

    Every cgspeed CMU BVH starts with one frame in a reference pose (all rotations zero but the legs and
    arms, ±17° and ±5°) at the position of the second frame; kept, it makes a one-frame jump of the whole
    body. It is recognised by an exactly unrotated root and at least 85% exactly unrotated joints while
    the next frame rotates most joints.
    """
    if clip.n_frames < 2:
        return clip
    eye = np.eye(3)
    moving = [j for j, c in enumerate(clip.channels) if any(ch.endswith("rotation") for ch in c)]
    still0 = np.mean([np.array_equal(clip.local_rotations[0, j], eye) for j in moving])
    still1 = np.mean([np.array_equal(clip.local_rotations[1, j], eye) for j in moving])
    if np.array_equal(clip.local_rotations[0, 0], eye) and still0 >= 0.85 and still1 < 0.5:
        return replace(clip, root_positions=clip.root_positions[1:], local_rotations=clip.local_rotations[1:],
                       translations=clip.translations[1:])
    return clip


def _our_rest_vector(body_joints: dict[str, np.ndarray], a: str, b: str) -> np.ndarray:
    if b == "FOOT":
        return FOOT_REST_DIRECTION_L * (1.0 if a.endswith(".L") else np.array([-1.0, 1.0, 1.0]))
    return body_joints[b] - body_joints[a]


def rest_alignments(body: BodyModel, cmu_rest: np.ndarray, cmu_index: dict[str, int]) -> np.ndarray:
    """(J, 3, 3) the fixed `A` of each of our joints' bones: minimal rotation for limbs, identity for the torso.

    `cmu_rest (K, 3)`: CMU rest joint positions in our axes. With every CMU rotation at rest, `H = A`
    puts our limbs along CMU's rest limbs.
    """
    rest = body.rest_joints.detach().double().cpu().numpy()
    ours = {n: rest[i] for i, n in enumerate(body.joint_names)}
    align = np.tile(np.eye(3), (len(body.joint_names), 1, 1))
    for j, name in enumerate(body.joint_names):
        drive = BONE_DRIVES[name]
        if drive.align is not None:
            (oa, ob), (ca, cb) = drive.align
            cmu_dir = cmu_rest[cmu_index[cb]] - cmu_rest[cmu_index[ca]]
            align[j] = minimal_rotation(_our_rest_vector(ours, oa, ob), cmu_dir)
    return align


def local_from_world(world: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    """Per-bone local rotations `H_parent^T H` (T, J − 1, 3, 3) from world rotations (T, J, 3, 3) of all joints."""
    p = np.array(parents[1:])
    return np.swapaxes(world[:, p], -1, -2) @ world[:, 1:]


def _pose(body: BodyModel, local: np.ndarray, root: np.ndarray,
          transl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest sole vertex (T,) and joints (T, J, 3), posing the body in chunks of 512 frames."""
    soles = body.parts["soles"]
    out, joints = [], []
    with torch.no_grad():
        for s in range(0, len(local), 512):
            res = body.forward_rotmats(torch.as_tensor(local[s:s + 512], dtype=body.dtype),
                                       torch.as_tensor(root[s:s + 512], dtype=body.dtype),
                                       torch.as_tensor(transl[s:s + 512], dtype=body.dtype))
            out.append(res.vertices[:, soles, 2].min(1).values.double().numpy())
            joints.append(res.joints.double().numpy())
    return np.concatenate(out), np.concatenate(joints)


def _leg_length(p: np.ndarray, hip: int, knee: int, ankle: int) -> float:
    return float(np.linalg.norm(p[knee] - p[hip]) + np.linalg.norm(p[ankle] - p[knee]))


def cmu_height_m(clip: BVHClip) -> float:
    """Standing height of the CMU rest skeleton in metres: toe tips (end sites) to head top, at `CMU_UNIT_M`."""
    rest = clip.rest_positions() * CMU_UNIT_M @ CMU_TO_WORLD.T
    ci = {n: i for i, n in enumerate(clip.joint_names)}
    toe_tips = [ci[n] for n in ("LeftToeBase_end", "RightToeBase_end") if n in ci] or [ci["LeftToeBase"]]
    return float(rest[ci.get("Head_end", ci["Head"]), 2] - rest[toe_tips, 2].min())


def cmu_positions_m(clip: BVHClip, fps: float | None = CORPUS_FPS) -> np.ndarray:
    """(T, K, 3) CMU joint positions in metres and our axes, as `retarget_cmu` sees them.

    The reference frame is dropped and the clip resampled to `fps` first.
    """
    clip = drop_reference_frame(clip)
    if fps is not None and abs(fps - clip.fps) > 1e-6:
        clip = resample(clip, fps)
    return clip.forward_kinematics()[0] * CMU_UNIT_M @ CMU_TO_WORLD.T


def tracking_errors(body: BodyModel, joints: np.ndarray, root: np.ndarray, cmu_pos: np.ndarray,
                    cmu_names: tuple[str, ...], cmu_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and `ERROR_JOINTS` joint (T, K): normalised distance, and its motion part (see the module docstring).

    `joints (T, J, 3)` and `root (T, 3, 3)` ours; `cmu_pos (T, K', 3)` CMU's in metres, our axes. Both sets
    relative to their hip centre over their standing height, times ours; the offsets are taken in our
    pelvis frame, where proportion differences stay put, and the motion part subtracts their clip mean.
    """
    names = body.joint_names
    ci = {n: i for i, n in enumerate(cmu_names)}
    ours_h = body.rest_height_m
    a = joints[:, [names.index(n) for n in ERROR_JOINTS]]
    a = (a - joints[:, [names.index("upperleg01.L"), names.index("upperleg01.R")]].mean(1, keepdims=True)) / ours_h
    b = cmu_pos[:, [ci[n] for n in ERROR_JOINTS.values()]]
    b = (b - cmu_pos[:, [ci["LeftUpLeg"], ci["RightUpLeg"]]].mean(1, keepdims=True)) / cmu_height
    offset = np.einsum("tji,tkj->tki", root, a - b) * ours_h  # (T, K, 3) metres, pelvis frame
    return np.linalg.norm(offset, axis=-1), np.linalg.norm(offset - offset.mean(0), axis=-1)


def retarget_cmu(clip: BVHClip, body: BodyModel, fps: float | None = CORPUS_FPS) -> RetargetResult:
    """Retarget a CMU BVH clip onto `body` (Anny's rig) at `fps` (None: the clip's own rate).

    See the module docstring for the method; raises `MotionFileError` for a clip without CMU's joints.
    """
    check_cmu_skeleton(clip)
    missing = [b for b in body.joint_names if b not in BONE_DRIVES]
    if missing:
        raise MotionFileError(clip.source, f"cannot be retargeted onto body {body.name!r}: no CMU driver for "
                              f"{', '.join(missing[:5])}", "retarget onto Anny's anny-notoes-nohands rig")
    clip = drop_reference_frame(clip)
    if fps is not None and abs(fps - clip.fps) > 1e-6:
        clip = resample(clip, fps)
    c = CMU_TO_WORLD
    cmu_pos, cmu_rot = clip.forward_kinematics()  # file units and axes
    cmu_pos = cmu_pos * CMU_UNIT_M @ c.T  # metres, our axes
    cmu_rot = c @ cmu_rot @ c.T  # C W C^T
    cmu_rest = clip.rest_positions() * CMU_UNIT_M @ c.T
    ci = {n: i for i, n in enumerate(clip.joint_names)}
    names = body.joint_names

    # rotations: H = C W C^T A per bone, then local ones along our hierarchy
    align = rest_alignments(body, cmu_rest, ci)
    drivers = [ci[BONE_DRIVES[n].cmu] for n in names]
    world = cmu_rot[:, drivers] @ align
    local = local_from_world(world, body.parents)
    root = world[:, 0]

    # translation: our hip centre on CMU's, scaled by the leg lengths; then the clip's feet on z = 0
    rest = body.rest_joints.detach().double().cpu().numpy()
    our_leg = np.mean([_leg_length(rest, names.index(f"upperleg01.{s}"), names.index(f"lowerleg01.{s}"),
                                   names.index(f"foot.{s}")) for s in "LR"])
    cmu_leg = np.mean([_leg_length(cmu_rest, ci[f"{s}UpLeg"], ci[f"{s}Leg"], ci[f"{s}Foot"])
                       for s in ("Left", "Right")])
    leg_scale = float(our_leg / cmu_leg)
    hips = [names.index("upperleg01.L"), names.index("upperleg01.R")]
    cmu_hips = [ci["LeftUpLeg"], ci["RightUpLeg"]]
    pelvis = [names.index("pelvis.L"), names.index("pelvis.R")]  # on the root; they rotate the hip offsets
    our_hip_centre = np.einsum("tkij,kj->tki", world[:, pelvis], rest[hips] - rest[pelvis]).mean(1)
    transl = cmu_pos[:, cmu_hips].mean(1) * leg_scale - our_hip_centre
    soles_z, joints = _pose(body, local, root, transl)
    floor = float(np.percentile(soles_z, FLOOR_PERCENTILE))
    transl[:, 2] -= floor
    joints[..., 2] -= floor

    # how well our joints follow CMU's, normalised by standing height
    cmu_h = cmu_height_m(clip)
    dist, motion = tracking_errors(body, joints, root, cmu_pos, clip.joint_names, cmu_h)
    rest_joints = _pose(body, local_from_world(align[None], body.parents), np.eye(3)[None], np.zeros((1, 3)))[1]
    rest_err = tracking_errors(body, rest_joints, np.eye(3)[None], cmu_rest[None], clip.joint_names, cmu_h)[0]

    # limb directions: exact by construction, checked against CMU's own FK
    angles = []
    for oa, ob, ca, cb in (("upperleg01", "lowerleg01", "UpLeg", "Leg"), ("lowerleg01", "foot", "Leg", "Foot"),
                           ("upperarm01", "lowerarm01", "Arm", "ForeArm"), ("lowerarm01", "wrist", "ForeArm", "Hand")):
        for s, cs in (("L", "Left"), ("R", "Right")):
            u = joints[:, names.index(f"{ob}.{s}")] - joints[:, names.index(f"{oa}.{s}")]
            v = cmu_pos[:, ci[f"{cs}{cb}"]] - cmu_pos[:, ci[f"{cs}{ca}"]]
            cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
            angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return RetargetResult(
        local=local, root=root, transl=transl, joints=joints, fps=clip.fps, error_m=float(dist.mean()),
        error_rest_m=float(rest_err.mean()), motion_error_m=float(motion.mean()),
        per_joint_error_m={n: float(d) for n, d in zip(ERROR_JOINTS, dist.mean(0))},
        direction_error_deg=float(np.mean(angles)), source_height_m=cmu_h, leg_scale=leg_scale,
        floor_shift_m=-floor, lowest_sole_z=soles_z - floor)


__all__ = ["retarget_cmu", "RetargetResult", "BONE_DRIVES", "BoneDrive", "CMU_UNIT_M", "CMU_TO_WORLD",
           "ERROR_JOINTS", "check_cmu_skeleton", "drop_reference_frame", "minimal_rotation", "rest_alignments",
           "local_from_world", "cmu_height_m", "cmu_positions_m", "tracking_errors"]
