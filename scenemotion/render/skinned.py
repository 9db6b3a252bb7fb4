"""Skinned binary glTF 2.0 of one sample: the default `motion.glb` (issue 17), an armature Blender can edit.

Last step of the pipeline (outputs). The body is linear blend skinning from a bind pose (Anny:
`AnnyBody.forward_rotmats`), so the file reproduces it exactly rather than approximately:

- the J joints are nodes in the body's hierarchy; joint j's rest TRS is (rest offset from its parent,
  identity) and its animated rotation is the pose code's rotation of bone j relative to its parent
  (world-aligned rest axes: glTF composes parent · local exactly as our kinematics do); the root joint
  (the pelvis) is also animated in translation (`transl`). The other joints' translations never change
  and are not animated;
- inverse bind matrix j = [R_bind_j | −R_bind_j · head_bind_j] (Anny's `bind_rotations`, `bind_joints`),
  so joint matrix j = [H_j R_bind_j | head_j − H_j R_bind_j head_bind_j], the transform LBS applies;
- every skin influence is kept, sorted by weight: the body has up to 9 per vertex, so JOINTS_0..2 /
  WEIGHTS_0..2 (a viewer that reads only the first set, such as three.js, gets the top 4 renormalised);
- one animation `motion`, keyframe k at frame k / fps, LINEAR; quaternions are sign-continuous in time so
  component-wise interpolation (Blender's f-curves) and slerp agree.

Axes: the joints hang under node `world_z_up`, which rotates our z-up world by −90° about x into glTF's
y-up (as `glb.write_animated_glb` does); the skinned mesh node is a scene root without a transform, as
glTF asks. The room is either `room.glb` once per scene (`write_room_glb`, the default: `asset.extras.room`
names it relatively) with the same root rotation, so both line up when imported together, or embedded.

Read back (the tests' 1 mm check, independent of this writer's math): `glb.skinned_vertices`.

Size for T frames and J joints (float32): T × (16 J + 12 + 4) bytes of animation plus the bind mesh
(Anny low-res: 1229 vertices, ~135 kB). 400 frames: 0.38 MB (384,240 bytes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from scenemotion.body import pose_code
from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.render.glb import (
    _ARRAY_BUFFER,
    _FLOAT,
    DEFAULT_BODY_COLOR,
    DEFAULT_SCENE_COLOR,
    GENERATOR,
    Z_UP_TO_Y_UP,
    _Builder,
    _indices,
    _material,
    _rgba,
    _room_mesh,
    skinned_vertices,
    vertex_normals,
    write_glb,
)

if TYPE_CHECKING:  # annotations only
    from scenemotion.body.base import BodyModel

#: `asset.extras.format` of a skinned motion.glb
MOTION_FORMAT = "scenemotion.motion-glb/1"


@dataclass(frozen=True)
class SkinRig:
    """What a skinned glTF needs of a body: skeleton, bind mesh, skin weights and inverse bind matrices.

    World-aligned metres, z up; `offsets[j]` is joint j's rest position minus its parent's (the root's: the
    rest pelvis position); `local_bone[j]` is the pose-code bone that rotates joint j (−1: never rotated)."""

    body_model: str  #: e.g. "anny/lowres"
    joint_names: tuple[str, ...]  #: (J,)
    parents: tuple[int, ...]  #: (J,), −1 for the root
    offsets: np.ndarray  #: (J, 3)
    bind_vertices: np.ndarray  #: (V, 3) the mesh the inverse bind matrices refer to
    faces: np.ndarray  #: (F, 3)
    weights: np.ndarray  #: (V, J) dense skin weights, rows sum to 1
    inverse_bind: np.ndarray  #: (J, 4, 4)
    local_bone: tuple[int, ...]  #: (J,) pose-code bone of each joint; joint 0 takes global_orient

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)


def rig_from_body(body: BodyModel) -> SkinRig:
    """The rig of `body`: Anny's own bind pose when it has one (`bind_vertices`, `bind_joints`,
    `bind_rotations`: exact), else its rest pose as the bind pose (exact for a pure-LBS body)."""
    f64 = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    rest = f64(body.rest_joints)
    parents = tuple(int(p) for p in body.parents)
    offsets = rest - rest[[max(p, 0) for p in parents]]
    offsets[0] = rest[0]
    n_joint = len(parents)
    if all(hasattr(body, k) for k in ("bind_vertices", "bind_joints", "bind_rotations")):
        verts, heads, rots = f64(body.bind_vertices), f64(body.bind_joints), f64(body.bind_rotations)
    else:
        verts, heads, rots = f64(body.rest_vertices), rest, np.tile(np.eye(3), (n_joint, 1, 1))
    ibm = np.tile(np.eye(4), (n_joint, 1, 1))
    ibm[:, :3, :3] = rots
    ibm[:, :3, 3] = -np.einsum("jab,jb->ja", rots, heads)
    bones = {name: k for k, name in enumerate(body.bone_names)}
    local_bone = tuple(-1 if j == 0 else bones.get(name, -1) for j, name in enumerate(body.joint_names))
    return SkinRig(body.model_id, tuple(body.joint_names), parents, offsets, verts,
                   body.faces.cpu().numpy().astype(np.int64), f64(body.skin_weights), ibm, local_bone)


def local_rotations(rig: SkinRig, pose: np.ndarray, global_orient: np.ndarray) -> np.ndarray:
    """`(T, J, 3, 3)` float64 rotation of each joint relative to its parent (joint 0: in the world) from the
    pose code `(T, D)` and 6D `global_orient (T, 6)`."""
    pose = np.asarray(pose, np.float64)
    orient = np.asarray(global_orient, np.float64)
    n = len(pose)
    if pose.ndim != 2 or pose.shape[1] % 6 or orient.shape != (n, 6):
        raise BodyInputError(f"pose (T, 6 N) and global_orient (T, 6) expected, got {pose.shape} and {orient.shape}")
    bones = pose_code.decode(torch.as_tensor(pose)).numpy()  # (T, N, 3, 3)
    out = np.tile(np.eye(3), (n, rig.num_joints, 1, 1))
    out[:, 0] = pose_code.sixd_to_rotmat(torch.as_tensor(orient)).numpy()
    for j, k in enumerate(rig.local_bone):
        if j and k >= 0:
            if k >= bones.shape[1]:
                raise BodyInputError(f"pose has {bones.shape[1]} bones; joint {rig.joint_names[j]!r} needs bone {k}")
            out[:, j] = bones[:, k]
    return out


def continuous_quaternions(rotations: np.ndarray) -> np.ndarray:
    """`(T, ..., 4)` glTF quaternions (x, y, z, w) of rotations `(T, ..., 3, 3)`, each frame's sign chosen
    nearest the previous frame's (the first frame with w >= 0): the same rotations, no flips in time."""
    shape = rotations.shape[:-2]
    q = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat().reshape(*shape, 4)
    if not len(q):
        return q
    step = np.sign(np.sum(q[1:] * q[:-1], axis=-1, keepdims=True))
    first = np.where(q[:1, ..., 3:4] < 0, -1.0, 1.0)
    sign = np.cumprod(np.concatenate([first, np.where(step == 0, 1.0, step)]), axis=0)
    return q * sign


def skin_sets(weights: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Dense weights `(V, J)` → (joints `(V, 4 S)` uint8/uint16, weights `(V, 4 S)` float32): every influence
    above `eps`, heaviest first, padded with joint 0 at weight 0, each row summing to 1 in float32."""
    w = np.where(np.asarray(weights, np.float64) > eps, weights, 0.0)
    if (w.sum(1) <= 0).any():
        raise BodyInputError("a vertex has no skin weight above 1e-6; the body's skin_weights rows must sum to 1")
    order = np.argsort(-w, axis=1, kind="stable")
    count = int((w > 0).sum(1).max())
    slots = 4 * -(-count // 4)
    idx = order[:, :slots]
    val = np.take_along_axis(w, idx, 1)
    val = val / val.sum(1, keepdims=True)
    idx = np.where(val > 0, idx, 0)
    out = val.astype(np.float32)
    out[:, 0] += (1.0 - out.astype(np.float64).sum(1)).astype(np.float32)  # float32 rows sum to 1
    dtype = np.uint8 if weights.shape[1] <= 256 else np.uint16
    return np.ascontiguousarray(idx.astype(dtype)), np.ascontiguousarray(out)


def write_skinned_glb(path: str | Path, rig: SkinRig, pose: np.ndarray, global_orient: np.ndarray,
                      transl: np.ndarray, fps: float, *, extras: Mapping[str, Any] | None = None,
                      room: Any | None = None, body_color: Sequence[float] = DEFAULT_BODY_COLOR,
                      scene_color: Sequence[float] = DEFAULT_SCENE_COLOR) -> Path:
    """Write the body of `rig` moving by `pose (T, D)`, `global_orient (T, 6)`, `transl (T, 3)` (world z-up
    metres) at `fps` as a skinned .glb, atomically; `room` (a `trimesh.Trimesh`, z-up) embeds the room,
    `extras` go into `asset.extras` (labels, conventions, the room file). Equal inputs give equal bytes."""
    transl = np.asarray(transl, np.float64)
    n_frames = len(transl)
    if n_frames < 1 or transl.shape != (n_frames, 3) or not np.isfinite(transl).all():
        raise BodyInputError(f"transl must be finite (T, 3) metres with T >= 1, got {transl.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps={fps}: must be a positive number of frames per second")
    rot = local_rotations(rig, pose, global_orient)
    if not np.isfinite(rot).all():
        raise BodyInputError("pose or global_orient contain NaN or infinity; check the motion before exporting it")
    quats = continuous_quaternions(rot).astype(np.float32)  # (T, J, 4)
    b = _Builder()
    materials: list[dict[str, Any]] = []
    meshes: list[dict[str, Any]] = []
    n_joint = rig.num_joints
    nodes: list[dict[str, Any]] = [{"name": "world_z_up", "rotation": list(Z_UP_TO_Y_UP), "children": [1]}]
    for j, name in enumerate(rig.joint_names):
        node: dict[str, Any] = {"name": name, "translation": [float(x) for x in rig.offsets[j]]}
        children = [1 + c for c, p in enumerate(rig.parents) if p == j and c != j]
        if children:
            node["children"] = children
        nodes.append(node)
    if room is not None:
        room_mesh, mat = _room_mesh(b, room, _rgba(scene_color, "scene_color"), material=len(materials))
        meshes.append(room_mesh)
        materials.append(mat)
        nodes.append({"name": "room", "mesh": len(meshes) - 1})
        nodes[0]["children"].append(len(nodes) - 1)

    verts = np.asarray(rig.bind_vertices, np.float32)
    joints, weights = skin_sets(rig.weights)
    attrs = {"POSITION": b.array(verts, "VEC3", _ARRAY_BUFFER, min_max=True),
             "NORMAL": b.array(vertex_normals(rig.bind_vertices, rig.faces), "VEC3", _ARRAY_BUFFER)}
    for s in range(joints.shape[1] // 4):
        attrs[f"JOINTS_{s}"] = b.array(np.ascontiguousarray(joints[:, 4 * s:4 * s + 4]), "VEC4", _ARRAY_BUFFER)
        attrs[f"WEIGHTS_{s}"] = b.array(np.ascontiguousarray(weights[:, 4 * s:4 * s + 4]), "VEC4", _ARRAY_BUFFER)
    materials.append(_material("body", _rgba(body_color, "body_color"), double_sided=False))
    meshes.append({"name": "body", "primitives": [{"attributes": attrs, "indices": _indices(b, rig.faces, len(verts)),
                                                   "material": len(materials) - 1, "mode": 4}]})
    ibm = np.ascontiguousarray(np.asarray(rig.inverse_bind, np.float32).transpose(0, 2, 1))  # column-major
    skin = {"name": "armature", "inverseBindMatrices": b.array(ibm.reshape(-1), "MAT4"),
            "joints": list(range(1, 1 + n_joint)), "skeleton": 1}
    nodes.append({"name": "body", "mesh": len(meshes) - 1, "skin": 0})
    body_node = len(nodes) - 1

    times = (np.arange(n_frames) / float(fps)).astype(np.float32)
    t_acc = b.array(times, "SCALAR", min_max=True)
    rot_view = b.view(np.ascontiguousarray(quats.transpose(1, 0, 2)))  # (J, T, 4): one block per joint
    samplers = [{"input": t_acc, "output": b.accessor(rot_view, _FLOAT, n_frames, "VEC4", offset=j * n_frames * 16),
                 "interpolation": "LINEAR"} for j in range(n_joint)]
    channels = [{"sampler": j, "target": {"node": 1 + j, "path": "rotation"}} for j in range(n_joint)]
    samplers.append({"input": t_acc, "output": b.array(transl.astype(np.float32), "VEC3"), "interpolation": "LINEAR"})
    channels.append({"sampler": n_joint, "target": {"node": 1, "path": "translation"}})

    info: dict[str, Any] = {"format": MOTION_FORMAT, "fps": float(fps), "frames": int(n_frames),
                            "body_model": rig.body_model,
                            "up": "source world is z-up; node 'world_z_up' rotates it to glTF y-up",
                            **dict(extras or {})}
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": GENERATOR, "extras": info},
        "scene": 0,
        "scenes": [{"name": "scenemotion", "nodes": [0, body_node]}],
        "nodes": nodes, "meshes": meshes, "materials": materials, "skins": [skin],
        "animations": [{"name": "motion", "samplers": samplers, "channels": channels}],
    }
    return write_glb(path, doc, b)


__all__ = ["MOTION_FORMAT", "SkinRig", "rig_from_body", "local_rotations", "continuous_quaternions", "skin_sets",
           "write_skinned_glb", "skinned_vertices"]
