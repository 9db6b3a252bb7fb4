"""Anny motion -> SMPL-X motion, and SMPL-X motion -> an AMASS-style npz: how `--body smplx` reuses the
networks trained on Anny's pose code (docs/design.md "SMPL-X outputs").

Both bodies state rotations in the same world-aligned axes (z up, facing −Y), but their rest poses
differ (Anny: A-pose, bent elbows; SMPL-X: T-pose) and so do their skeletons. Each SMPL-X body joint
is driven by Anny bones (`SMPLX_FROM_ANNY`):
- `copy`: the SMPL-X joint takes the world rotation of one Anny bone (pelvis, spine, neck, head: both
  rests stand upright, only the joints sit at other heights; copying world rotations composes the
  Anny bones a SMPL-X joint spans, e.g. spine3 <- spine02·spine01);
- `limb`: thighs, shins, feet, collars, upper arms, forearms, hands: the world rotation of the
  Anny twist bone times the fixed rest alignment (least rotation of the SMPL-X rest bone onto Anny's),
  then the least rotation that puts the limb exactly along the posed Anny limb (its two joints);
- `rest`: the toes (Anny's rig has none) keep their rest pose relative to the foot.
Hands take SMPL-X's mean hand pose, jaw, eyes and expression stay neutral. The pelvis is placed at
Anny's pelvis, raised by the difference of the two rest pelvis heights, so both rest poses stand on
the same floor. `retarget_error` measures what this costs (see its docstring).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

import scenemotion.body.pose_code as pose_code
from scenemotion.body.base import BodyModel
from scenemotion.io.npz import write_npz

#: Anny's foot rest direction, ankle -> ball of the foot (as `datasets.retarget.FOOT_REST_DIRECTION_L`)
_FOOT_L = (0.0140, -0.1306, -0.0443)


def _limbs(side: str, s: str) -> dict[str, tuple[str, ...]]:
    """The limb rows of one side: SMPL-X joint -> ("limb", twist bone, from joint, to joint | "foot" | "hand")."""
    return {f"{side}_hip": ("limb", f"upperleg02.{s}", f"upperleg01.{s}", f"lowerleg01.{s}"),
            f"{side}_knee": ("limb", f"lowerleg02.{s}", f"lowerleg01.{s}", f"foot.{s}"),
            f"{side}_ankle": ("limb", f"foot.{s}", f"foot.{s}", "foot"),
            f"{side}_foot": ("rest",),
            f"{side}_collar": ("limb", f"shoulder01.{s}", f"clavicle.{s}", f"upperarm01.{s}"),
            f"{side}_shoulder": ("limb", f"upperarm02.{s}", f"upperarm01.{s}", f"lowerarm01.{s}"),
            f"{side}_elbow": ("limb", f"lowerarm02.{s}", f"lowerarm01.{s}", f"wrist.{s}"),
            f"{side}_wrist": ("limb", f"wrist.{s}", f"wrist.{s}", "hand")}


#: SMPL-X body joint -> how Anny drives it (module docstring)
SMPLX_FROM_ANNY: dict[str, tuple[str, ...]] = {
    "pelvis": ("copy", "root"), "spine1": ("copy", "spine04"), "spine2": ("copy", "spine03"),
    "spine3": ("copy", "spine01"), "neck": ("copy", "neck03"), "head": ("copy", "head"),
    **_limbs("left", "L"), **_limbs("right", "R")}

#: the bone each limb's rest direction runs to on SMPL-X (joint -> child joint)
_SMPLX_CHILD = {"hip": "knee", "knee": "ankle", "ankle": "foot", "collar": "shoulder", "shoulder": "elbow",
                "elbow": "wrist", "wrist": "middle1"}

#: Anny joint <-> SMPL-X joint pairs at the same anatomical place, where `retarget_error` compares them
CORRESPONDING_JOINTS: tuple[tuple[str, str], ...] = tuple(
    (a.replace("@", s), x.replace("@", side)) for s, side in (("L", "left"), ("R", "right"))
    for a, x in (("upperleg01.@", "@_hip"), ("lowerleg01.@", "@_knee"), ("foot.@", "@_ankle"),
                 ("upperarm01.@", "@_shoulder"), ("lowerarm01.@", "@_elbow"), ("wrist.@", "@_wrist"))
) + (("neck01", "neck"), ("head", "head"))

#: SMPL-X joint -> Anny joint name at the same place, for code that names Anny's joints (gait metrics)
ANNY_NAME_OF_SMPLX: dict[str, str] = {"pelvis": "root", **{x: a for a, x in CORRESPONDING_JOINTS}}


def _least_rotation(a: Tensor, b: Tensor) -> Tensor:
    """`(..., 3, 3)` rotations of least angle taking directions `a` onto `b` `(..., 3)` (any lengths)."""
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v, c = torch.linalg.cross(a, b, dim=-1), (a * b).sum(-1)
    zero = torch.zeros_like(c)
    k = torch.stack([zero, -v[..., 2], v[..., 1], v[..., 2], zero, -v[..., 0], -v[..., 1], v[..., 0], zero],
                    -1).reshape(*c.shape, 3, 3)
    eye = torch.eye(3, dtype=a.dtype).expand_as(k)
    return eye + k + k @ k / (1 + c).clamp_min(1e-9)[..., None, None]


def _world(body: BodyModel, local: Tensor, root: Tensor) -> tuple[Tensor, Tensor]:
    """Forward kinematics of `body` from `local (T, N, 3, 3)`, `root (T, 3, 3)`: world rotations `(T, J, 3, 3)`
    and joint positions relative to the root `(T, J, 3)`."""
    rest = body.rest_joints.detach().to(local.dtype)
    rot, pos = [root], [torch.zeros(root.shape[0], 3, dtype=local.dtype)]
    for j in range(1, len(body.parents)):
        p = body.parents[j]
        rot.append(rot[p] @ local[:, j - 1] if j - 1 < local.shape[1] else rot[p])
        pos.append(pos[p] + (rot[p] @ (rest[j] - rest[p])[:, None])[..., 0])
    return torch.stack(rot, 1), torch.stack(pos, 1)


@dataclass(frozen=True)
class SMPLXRetarget:
    """Anny pose code -> SMPL-X pose code, built once per pair of bodies (`retarget_to_smplx`)."""

    source: BodyModel  #: Anny (the networks' body)
    target: BodyModel  #: SMPL-X

    def __call__(self, pose: np.ndarray, global_orient: np.ndarray,
                 transl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Anny `(pose (T, 222), global_orient (T, 6), transl (T, 3))` -> SMPL-X `(pose (T, 126), (T, 6), (T, 3))`."""
        dt = torch.float64
        local = pose_code.decode(torch.as_tensor(np.asarray(pose), dtype=dt))
        root = pose_code.sixd_to_rotmat(torch.as_tensor(np.asarray(global_orient), dtype=dt))
        g, p = _world(self.source, local, root)
        a_idx = {n: i for i, n in enumerate(self.source.joint_names)}
        x_idx = {n: i for i, n in enumerate(self.target.joint_names)}
        a_rest = self.source.rest_joints.detach().to(dt)
        x_rest = self.target.rest_joints.detach().to(dt)
        world: dict[str, Tensor] = {}
        for name, (kind, *args) in SMPLX_FROM_ANNY.items():
            if kind == "copy":
                world[name] = g[:, a_idx[args[0]]]
            elif kind == "rest":
                world[name] = world[self.target.joint_names[self.target.parents[x_idx[name]]]]
            else:
                twist, start, end = args
                side, part = name.split("_")
                d_x = x_rest[x_idx[f"{side}_{_SMPLX_CHILD[part]}"]] - x_rest[x_idx[name]]
                if end in ("foot", "hand"):  # Anny's rig ends here: a fixed rest direction, carried by the bone
                    d_a = self._end_direction(end, side, a_rest, a_idx)
                    posed = (g[:, a_idx[twist]] @ d_a[:, None])[..., 0]
                else:
                    d_a = a_rest[a_idx[end]] - a_rest[a_idx[start]]
                    posed = p[:, a_idx[end]] - p[:, a_idx[start]]
                h0 = g[:, a_idx[twist]] @ _least_rotation(d_x, d_a)
                world[name] = _least_rotation((h0 @ d_x[:, None])[..., 0], posed) @ h0
        names = self.target.joint_names
        out_local = torch.stack([world[names[self.target.parents[x_idx[b]]]].transpose(-1, -2) @ world[b]
                                 for b in self.target.bone_names], 1)
        lift = float(self.target.rest_transl[2] - self.source.rest_transl[2])
        out_transl = np.asarray(transl, np.float64) + np.array([0.0, 0.0, lift])
        return (pose_code.encode(out_local).numpy().astype(np.float32),
                pose_code.rotmat_to_6d(world["pelvis"]).numpy().astype(np.float32), out_transl.astype(np.float32))

    @staticmethod
    def _end_direction(end: str, side: str, rest: Tensor, idx: dict[str, int]) -> Tensor:
        """Anny's rest direction past its last foot / hand joint: ankle -> ball of the foot, or the forearm's."""
        s = "L" if side == "left" else "R"
        if end == "foot":
            d = torch.tensor(_FOOT_L, dtype=rest.dtype)
            return d * torch.tensor([1.0 if s == "L" else -1.0, 1.0, 1.0], dtype=rest.dtype)
        return rest[idx[f"wrist.{s}"]] - rest[idx[f"lowerarm01.{s}"]]


def retarget_to_smplx(source: BodyModel, target: BodyModel) -> SMPLXRetarget:
    """The retargeting from `source` (Anny) to `target` (SMPL-X); checks that both rigs have the named joints."""
    missing = [a for kind, *args in SMPLX_FROM_ANNY.values() for a in args[:3]
               if kind != "rest" and a not in ("foot", "hand") and a not in source.joint_names]
    if missing or "left_middle1" not in target.joint_names:
        raise ValueError(f"retarget_to_smplx needs Anny's rig and SMPL-X; missing joints {missing}")
    return SMPLXRetarget(source, target)


def _skeleton_height(body: BodyModel, head: str, ankles: tuple[str, str]) -> float:
    """Rest height of the head joint above the mean of the ankle joints, metres."""
    z = body.rest_joints[:, 2].detach().double()
    return float(z[body.joint_names.index(head)] - sum(z[body.joint_names.index(a)] for a in ankles) / 2)


def retarget_error(source: BodyModel, target: BodyModel, pose: np.ndarray, global_orient: np.ndarray,
                   transl: np.ndarray) -> dict[str, float]:
    """How far the retargeted SMPL-X joints lie from Anny's at `CORRESPONDING_JOINTS`, in metres.

    Both skeletons' joints are taken relative to their pelvis; Anny's are scaled by the ratio of the two
    rest skeletons' heights (head joint above the ankles). `error_m` (mean) / `error_max_m` over frames and
    joints; `error_rest_m` is the same measure between the two rest poses (what proportions and rest
    postures differ by); `motion_error_m` removes the constant part (the differences in the pelvis frame
    minus their mean over the motion: what the retargeting adds as the body moves); `root_m` the largest
    pelvis distance, i.e. the rest-height lift."""
    src, (tp, to, tt) = np.asarray(pose), retarget_to_smplx(source, target)(pose, global_orient, transl)

    def rel(body: BodyModel, p: np.ndarray, o: np.ndarray, t: np.ndarray, names: list[str]) -> np.ndarray:
        with torch.no_grad():
            j = body(torch.as_tensor(p), torch.as_tensor(o), torch.as_tensor(t)).joints.double().numpy()
        idx = [body.joint_names.index(n) for n in names]
        return j[:, idx] - j[:, :1], j[:, 0]

    scale = _skeleton_height(target, "head", ("left_ankle", "right_ankle")) / _skeleton_height(
        source, "head", ("foot.L", "foot.R"))
    a_names, x_names = [a for a, _ in CORRESPONDING_JOINTS], [x for _, x in CORRESPONDING_JOINTS]
    a, a_root = rel(source, src.astype(np.float32), np.asarray(global_orient, np.float32),
                    np.asarray(transl, np.float32), a_names)
    x, x_root = rel(target, tp, to, tt, x_names)
    d = np.linalg.norm(a * scale - x, axis=-1)
    root = pose_code.sixd_to_rotmat(torch.as_tensor(to, dtype=torch.float64)).numpy()  # (T, 3, 3), as Anny's
    offset = np.einsum("tji,tkj->tki", root, a * scale - x)  # the differences in the pelvis frame
    moving = np.linalg.norm(offset - offset.mean(0), axis=-1)
    a0, _ = rel(source, *(v.numpy() for v in source.rest_inputs(1)), a_names)
    x0, _ = rel(target, *(v.numpy() for v in target.rest_inputs(1)), x_names)
    return {"error_m": float(d.mean()), "error_max_m": float(d.max()), "motion_error_m": float(moving.mean()),
            "error_rest_m": float(np.linalg.norm(a0 * scale - x0, axis=-1).mean()),
            "root_m": float(np.linalg.norm(a_root - x_root, axis=-1).max()), "height_ratio": float(scale)}


#: the keys of an AMASS-style npz (`amass_arrays`)
AMASS_KEYS = ("trans", "root_orient", "pose_body", "pose_hand", "pose_jaw", "pose_eye", "betas", "gender",
              "mocap_framerate", "surface_model_type", "num_betas", "frame")


def amass_arrays(body: BodyModel, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray,
                 fps: float) -> dict[str, np.ndarray]:
    """One SMPL-X motion `(T, ...)` of `body` (an `SMPLXBody`) as AMASS stores it, so that
    `smplx.SMPLX(model, use_pca=False, flat_hand_mean=True, batch_size=T)(betas, global_orient=root_orient,
    body_pose=pose_body, left_hand_pose=pose_hand[:, :45], right_hand_pose=pose_hand[:, 45:], transl=trans)`
    gives our vertices.

    Frame: AMASS's, z up, metres, which is our world (the scene's) frame: `root_orient` includes the
    y-up -> z-up turn of the SMPL-X model, and `trans` is the pelvis minus the rest pelvis of `betas`."""
    dt = torch.float64
    c = body.to_world.to(dt)
    p, o = torch.as_tensor(np.asarray(pose), dtype=dt), torch.as_tensor(np.asarray(global_orient), dtype=dt)
    n = p.shape[0]
    go, pose_body, trans = body.to_smplx_params(p, o, torch.as_tensor(np.asarray(transl), dtype=dt))
    root = c @ pose_code.axis_angle_to_rotmat(go)
    hands = torch.cat([pose_code.rotmat_to_axis_angle(body.left_hand_rotmats.to(dt)).reshape(-1),
                       pose_code.rotmat_to_axis_angle(body.right_hand_rotmats.to(dt)).reshape(-1)])
    del trans  # SMPL-X's own y-up translation; AMASS's is the z-up one below
    trans_world = torch.as_tensor(np.asarray(transl), dtype=dt) - body.smplx_pelvis.to(dt)[None]
    return {"trans": trans_world.numpy(), "root_orient": pose_code.rotmat_to_axis_angle(root).numpy(),
            "pose_body": pose_body.numpy(), "pose_hand": hands[None].expand(n, -1).numpy().copy(),
            "pose_jaw": np.zeros((n, 3)), "pose_eye": np.zeros((n, 6)),
            "betas": body.betas[0].detach().double().numpy(), "gender": np.array(body.gender),
            "mocap_framerate": np.float64(fps), "surface_model_type": np.array("smplx"),
            "num_betas": np.int64(body.betas.shape[1]),
            "frame": np.array(json.dumps({"up": "+z", "units": "m", "frame": "scene (world) frame, AMASS z-up",
                                          "hand_pose": "absolute (flat_hand_mean=True)"}))}


def write_amass_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write `amass_arrays` output atomically (an npz `np.load` reads, byte-identical for the same motion)."""
    return write_npz(path, arrays)
