"""`motion.bvh` of one sample: the body's skeleton and motion for BVH tools (issue 17).

Last step of the pipeline (outputs); read back by `scenemotion.datasets.bvh` and by `bvhio`.

What the file holds:
- skeleton: the body's J joints, root `root` (the pelvis), each OFFSET its rest offset from its parent;
  every leaf joint ends in an End Site at the farthest rest-pose vertex it carries (toe tip, fingertip,
  head top) so the leaf bone has a length;
- channels: the root `Xposition Yposition Zposition Zrotation Yrotation Xrotation` (its world position;
  its OFFSET is 0 0 0), every other joint `Zrotation Yrotation Xrotation`: intrinsic, local = Rz · Ry · Rx,
  degrees, each channel unwrapped in time (no ±360° jumps);
- axes: y up, as BVH tools expect. Our z-up world maps by (x, y, z) → (x, z, −y), the −90° rotation
  about x of the glTF files: the rest body stands along +Y facing +Z with its left side at +X. Rotations
  map as A · R · Aᵀ. Our pose rotations are relative to the parent in world-aligned rest axes, which are
  exactly BVH's parent-frame rotations with rest OFFSETs, so no bone-roll correction is needed;
- units: metres (Blender's BVH import at scale 1 gives a body of true size); Frame Time = 1 / fps (30 fps).

BVH has no comments and no labels: frame k of motion.bvh is frame k of the sample's motion.npz (same
count, same rate), whose `frame_actions` label it; glTF extras carry the same labels.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.io.atomic import atomic_path
from scenemotion.render.glb import Z_UP_TO_Y_UP_MATRIX
from scenemotion.render.skinned import SkinRig, local_rotations

#: intrinsic Euler order of every joint's rotation channels
EULER_ORDER = "ZYX"
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition") + tuple(f"{a}rotation" for a in EULER_ORDER)
JOINT_CHANNELS = tuple(f"{a}rotation" for a in EULER_ORDER)


def rest_positions(rig: SkinRig) -> np.ndarray:
    """`(J, 3)` rest-pose joint positions (z-up world metres): the offsets chained from the root."""
    out = np.zeros((rig.num_joints, 3))
    for j, p in enumerate(rig.parents):  # parents come before children
        out[j] = rig.offsets[j] if p < 0 else out[p] + rig.offsets[j]
    return out


def end_sites(rig: SkinRig) -> dict[int, np.ndarray]:
    """Leaf joint → End Site offset `(3,)` (z-up): to the farthest rest-pose vertex the joint carries most,
    or a quarter of its own bone along it when it carries none."""
    heads = rest_positions(rig)
    ibm = rig.inverse_bind
    # rest-pose mesh: joint matrices [I | head_j], times the inverse bind matrices, blended by the weights
    per_joint = np.einsum("jab,vb->vja", ibm[:, :3, :3], rig.bind_vertices) + (ibm[:, :3, 3] + heads)[None]
    rest = np.einsum("vj,vja->va", rig.weights, per_joint)
    owner = np.argmax(rig.weights, axis=1)
    leaves = [j for j in range(rig.num_joints) if j not in rig.parents[1:]]
    out = {}
    for j in leaves:
        mine = rest[owner == j] - heads[j]
        if len(mine):
            out[j] = mine[int(np.argmax(np.linalg.norm(mine, axis=1)))]
        else:
            out[j] = 0.25 * rig.offsets[j] if np.linalg.norm(rig.offsets[j]) > 1e-6 else np.array([0.0, 0.0, 0.05])
    return out


def _order(rig: SkinRig) -> list[int]:
    """Joints depth first from the root, children in index order: the file's joint order."""
    children = {j: [c for c, p in enumerate(rig.parents) if p == j and c != j] for j in range(rig.num_joints)}
    out, stack = [], [0]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(reversed(children[j]))
    return out


def _vec(v: np.ndarray) -> str:
    return " ".join(f"{float(x):.6f}" for x in v)


def bvh_hierarchy(rig: SkinRig) -> str:
    """The HIERARCHY section (y-up, metres)."""
    a = Z_UP_TO_Y_UP_MATRIX
    ends = end_sites(rig)
    children = {j: [c for c, p in enumerate(rig.parents) if p == j and c != j] for j in range(rig.num_joints)}
    lines = ["HIERARCHY"]

    def block(j: int, depth: int) -> None:
        pad = "\t" * depth
        name = rig.joint_names[j]
        if any(ch.isspace() for ch in name) or not name:
            raise ConfigError(f"joint name {name!r} cannot be written to BVH (no whitespace allowed)")
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        offset = np.zeros(3) if j == 0 else a @ rig.offsets[j]
        lines.append(f"{pad}\tOFFSET {_vec(offset)}")
        chans = ROOT_CHANNELS if j == 0 else JOINT_CHANNELS
        lines.append(f"{pad}\tCHANNELS {len(chans)} {' '.join(chans)}")
        for c in children[j]:
            block(c, depth + 1)
        if j in ends:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {_vec(a @ ends[j])}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    block(0, 0)
    return "\n".join(lines) + "\n"


def bvh_channels(rig: SkinRig, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """`(T, 6 + 3 (J − 1))` channel values in file order: root position (metres, y-up) and rotation, then
    each joint's Euler angles (degrees, unwrapped in time)."""
    a = Z_UP_TO_Y_UP_MATRIX
    rot = local_rotations(rig, pose, global_orient)  # (T, J, 3, 3) z-up
    rot_y = a[None, None] @ rot @ a.T[None, None]
    order = _order(rig)
    with warnings.catch_warnings():  # gimbal lock: the angles still give the same matrix
        warnings.simplefilter("ignore", UserWarning)
        euler = Rotation.from_matrix(rot_y[:, order].reshape(-1, 3, 3)).as_euler(EULER_ORDER, degrees=True)
    euler = np.unwrap(euler.reshape(len(rot), len(order), 3), period=360.0, axis=0)
    root = np.asarray(transl, np.float64) @ a.T
    return np.concatenate([root, euler.reshape(len(rot), -1)], axis=1)


def write_bvh(path: str | Path, rig: SkinRig, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray,
              fps: float) -> Path:
    """Write the motion `pose (T, D)`, `global_orient (T, 6)`, `transl (T, 3)` (z-up world) of `rig`'s body
    at `fps` as a BVH file (module docstring: axes, units, channels), atomically. Equal inputs, equal bytes."""
    transl = np.asarray(transl, np.float64)
    if transl.ndim != 2 or transl.shape[1] != 3 or len(transl) < 1 or not np.isfinite(transl).all():
        raise BodyInputError(f"transl must be finite (T, 3) metres with T >= 1, got {transl.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps={fps}: must be a positive number of frames per second")
    values = bvh_channels(rig, pose, global_orient, transl)
    if not np.isfinite(values).all():
        raise BodyInputError("pose or global_orient contain NaN or infinity; check the motion before exporting it")
    values = values + 0.0  # an exact -0.0 prints as 0.0
    row = " ".join(["%.6f"] * 3 + ["%.4f"] * (values.shape[1] - 3))
    motion = "\n".join(row % tuple(r) for r in values)
    text = (bvh_hierarchy(rig) + f"MOTION\nFrames: {len(values)}\nFrame Time: {1.0 / float(fps):.8f}\n"
            + motion + "\n")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii", newline="\n")
    return path


__all__ = ["EULER_ORDER", "rest_positions", "end_sites", "bvh_hierarchy", "bvh_channels", "write_bvh"]
