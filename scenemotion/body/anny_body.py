"""The default body: Anny (rig `anny-notoes-nohands`) posed by our own forward kinematics and linear blend skinning.

At run time nothing of the `anny` package is built or imported: `data/body/anny_<topology>.npz`
(written once by `python -m scenemotion.body.build`) holds the rest mesh, joints and skinning
weights of one phenotype, and this module poses them. The kinematics are Anny's `local-ref`
parameterization, so `forward` matches `anny.Anny(...)(pose_parameters)` to float32 round-off
(the build checks it, and the shipped file carries Anny's own output for the tests to compare).

Joints are the 38 bone heads; joint 0 `root` is the pelvis. Pose code bone order (index: bone):
0 pelvis.L, 1 upperleg01.L, 2 upperleg02.L, 3 lowerleg01.L, 4 lowerleg02.L, 5 foot.L, 6 pelvis.R,
7 upperleg01.R, 8 upperleg02.R, 9 lowerleg01.R, 10 lowerleg02.R, 11 foot.R, 12 spine05, 13 spine04,
14 spine03, 15 spine02, 16 spine01, 17 clavicle.L, 18 shoulder01.L, 19 upperarm01.L, 20 upperarm02.L,
21 lowerarm01.L, 22 lowerarm02.L, 23 wrist.L, 24-30 the same for .R, 31 neck01, 32 neck02, 33 neck03,
34 head, 35 eye.L, 36 eye.R (`pose_dim` = 6 x 37 = 222). Bone k's 6D block is `pose[:, 6k:6k+6]`.
The zero pose (identity code) is Anny's: within 3° of Anny's bind mesh, arms in an A-pose.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from scenemotion.body.base import BodyModel, BodyOutput
from scenemotion.body.kinematics import JointTree, pose_transforms, tree_transforms
from scenemotion.body.parts import PartBones
from scenemotion.errors import BodyModelError, UnknownBodyModelError

#: our topology names -> Anny topology specs
TOPOLOGIES: dict[str, str] = {"lowres": "notoes_collapse10pc", "full": "anny"}
RIG = "anny-notoes-nohands"
DATA_FORMAT = "scenemotion.body.anny/1"
REQUIRED_ARRAYS = ("rest_joints", "bind_vertices", "bind_joints", "bind_rotations", "parents", "joint_names",
                   "faces", "skin_indices", "skin_weights", "meta")

ANNY_PART_BONES = PartBones(
    left_foot=("foot.L",), right_foot=("foot.R",),
    left_hand=("wrist.L",), right_hand=("wrist.R",),
    seat=("root", "pelvis.L", "pelvis.R", "upperleg01.L", "upperleg01.R", "upperleg02.L", "upperleg02.R"),
    back=("spine05", "spine04", "spine03", "spine02", "spine01"),
    pelvis="root", left_knee="lowerleg01.L", right_knee="lowerleg01.R", neck="neck01",
    left_hip="upperleg01.L", right_hip="upperleg01.R",
)


def data_dir() -> Path:
    """Folder of the shipped body data: `$SCENEMOTION_BODY_DATA`, else `<repo>/data/body`."""
    env = os.environ.get("SCENEMOTION_BODY_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "data" / "body"


def data_path(topology: str, directory: str | Path | None = None) -> Path:
    """Path of the shipped `anny_<topology>.npz`."""
    if topology not in TOPOLOGIES:
        raise UnknownBodyModelError("topology", topology, tuple(TOPOLOGIES))
    return Path(directory or data_dir()) / f"anny_{topology}.npz"


def read_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a body data file, checked for completeness; raises `BodyModelError` naming the fix."""
    path = Path(path)
    fix = "rebuild it with `python -m scenemotion.body.build` (needs the `anny` package; a few minutes)"
    if not path.exists():
        raise BodyModelError(f"{path}: body data file is missing; {fix}")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except Exception as exc:  # zip/npy errors of a truncated or garbled file
        raise BodyModelError(f"{path}: body data file is unreadable ({exc}); {fix}") from exc
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise BodyModelError(f"{path}: body data file lacks {missing}; {fix}")
    meta = json.loads(str(arrays["meta"]))
    if meta.get("format") != DATA_FORMAT:
        raise BodyModelError(f"{path}: body data format {meta.get('format')!r}, expected {DATA_FORMAT!r}; {fix}")
    return arrays


def kinematic_levels(parents: tuple[int, ...]) -> list[tuple[list[int], list[int]]]:
    """Joints by depth: per level, the joints and each one's parent position within the previous level."""
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents[1:], start=1):
        children[p].append(j)
    levels = [([0], [0])]
    while True:
        prev = levels[-1][0]
        joints, parent_pos = [], []
        for pos, p in enumerate(prev):
            for c in children[p]:
                joints.append(c)
                parent_pos.append(pos)
        if not joints:
            return levels
        levels.append((joints, parent_pos))


class AnnyBody(BodyModel):
    """Anny at one fixed phenotype; `topology` is "lowres" (notoes_collapse10pc) or "full" (anny)."""

    name = "anny"

    def __init__(self, arrays: Mapping[str, np.ndarray], topology: str, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.topology = topology
        self.meta: dict[str, Any] = json.loads(str(arrays["meta"]))
        self.joint_names = tuple(str(s) for s in arrays["joint_names"])
        self.parents = tuple(int(p) for p in arrays["parents"])
        self.bone_names = self.joint_names[1:]
        self.part_bones = ANNY_PART_BONES
        self.phenotype: dict[str, float] = dict(self.meta["phenotype"])

        n_vert, n_joint = arrays["bind_vertices"].shape[0], len(self.joint_names)
        dense = np.zeros((n_vert, n_joint), dtype=np.float64)
        np.add.at(dense, (np.arange(n_vert)[:, None], arrays["skin_indices"].astype(np.int64)),
                  arrays["skin_weights"].astype(np.float64))
        rest_joints = torch.as_tensor(arrays["rest_joints"], dtype=dtype)
        parent_idx = torch.tensor([0, *self.parents[1:]])
        self.register_buffer("faces", torch.as_tensor(arrays["faces"].astype(np.int64)), persistent=False)
        self.register_buffer("rest_joints", rest_joints, persistent=False)
        self.register_buffer("bone_offsets", rest_joints - rest_joints[parent_idx], persistent=False)
        self.register_buffer("skin_weights", torch.as_tensor(dense, dtype=dtype), persistent=False)
        # Anny's bind pose (its "rest" mesh) and each bone's rotation from it to the zero pose
        self.register_buffer("bind_vertices", torch.as_tensor(arrays["bind_vertices"], dtype=dtype), persistent=False)
        self.register_buffer("bind_joints", torch.as_tensor(arrays["bind_joints"], dtype=dtype), persistent=False)
        self.register_buffer("bind_rotations", torch.as_tensor(arrays["bind_rotations"], dtype=dtype),
                             persistent=False)
        # LBS as one GEMM: vertex v = sum_j,k [G_j | t_j][:, k] w_vj [v_bind; 1]_k; column v holds w_vj [v_bind; 1]_k
        bind_h = torch.cat([self.bind_vertices, torch.ones_like(self.bind_vertices[:, :1])], 1)  # (V, 4)
        skin_bind = (self.skin_weights[:, :, None] * bind_h[:, None, :]).reshape(n_vert, -1)  # (V, 4 J)
        self.register_buffer("skin_bind", skin_bind.T.contiguous(), persistent=False)  # (4 J, V)

        self._levels = kinematic_levels(self.parents)
        order = [j for joints, _ in self._levels for j in joints]
        self._inverse = torch.as_tensor(np.argsort(order))
        self._level_joints = [torch.tensor(joints) for joints, _ in self._levels]
        self._level_parents = [torch.tensor(pos) for _, pos in self._levels]
        #: pose through `kinematics` (compiled, hand-written backward) on the CPU; False: plain torch level by level
        self.compiled_kinematics = True
        self._tree = JointTree(self.parents, order, self.bone_offsets, self.bind_rotations, self.bind_joints)
        # the rest mesh is the zero pose (identity code), standing on z = 0
        self.register_buffer("rest_vertices", torch.zeros(n_vert, 3, dtype=dtype), persistent=False)
        with torch.no_grad():
            eye = torch.eye(3, dtype=dtype)
            self.rest_vertices = self.forward_rotmats(eye.expand(1, n_joint - 1, 3, 3), eye[None],
                                                      rest_joints[:1]).vertices[0]
        self.to(device)

    @classmethod
    def load(cls, topology: str = "lowres", device: torch.device | str = "cpu", *,
             data_directory: str | Path | None = None) -> "AnnyBody":
        """The shipped body of `topology` (another phenotype: `scenemotion.body.factory.load_body`)."""
        return cls(read_arrays(data_path(topology, data_directory)), topology, device)

    def forward(self, pose: Tensor, global_orient: Tensor, transl: Tensor,
                vertex_ids: Tensor | None = None) -> BodyOutput:
        """`BodyModel.forward`; on the CPU the codes' Gram–Schmidt and the kinematics are one compiled pass
        (`kinematics.pose_transforms`), the same numbers to float round-off."""
        if not (self.compiled_kinematics and self.rest_vertices.device.type == "cpu"):
            return super().forward(pose, global_orient, transl, vertex_ids)
        self._check_inputs(pose, global_orient, transl)
        vertex_ids = self.check_vertex_ids(vertex_ids)
        rows, joints_world = pose_transforms(self._tree, pose.to(self.dtype), global_orient.to(self.dtype),
                                             transl.to(self.dtype))
        return self._skin(rows, joints_world, vertex_ids)

    def forward_rotmats(self, local: Tensor, root: Tensor, transl: Tensor,
                        vertex_ids: Tensor | None = None) -> BodyOutput:
        """Anny `local-ref` kinematics (H_c = H_p D_c, joint_c = joint_p + H_p offset_c), then LBS from the bind pose.

        With `vertex_ids (K,)` only those vertices are skinned (the cost of LBS scales with K).
        """
        vertex_ids = self.check_vertex_ids(vertex_ids)
        if self.compiled_kinematics and self.rest_vertices.device.type == "cpu":
            rows, joints_world = tree_transforms(self._tree, local, root, transl)
        else:
            rows, joints_world = self._tree_transforms_torch(local, root, transl)
        return self._skin(rows, joints_world, vertex_ids)

    def _skin(self, rows: Tensor, joints_world: Tensor, vertex_ids: Tensor | None) -> BodyOutput:
        """Linear blend skinning of `vertex_ids` (all: None) from the rows `(B, 3, 4 J)` of `[G | t]`."""
        skin_bind = self.skin_bind if vertex_ids is None else self._skin_bind_of(vertex_ids)  # (4 J, V)
        batch = rows.shape[0]
        # one GEMM over all states and joints: (3 B, 4 J) @ (4 J, V), rows (b, i), inner (j, k); wide V is fastest
        vertices = (rows.reshape(batch * 3, -1) @ skin_bind).reshape(batch, 3, -1).transpose(1, 2).contiguous()
        return BodyOutput(vertices=vertices, joints=joints_world)

    def _skin_bind_of(self, vertex_ids: Tensor) -> Tensor:
        """`skin_bind[:, vertex_ids]`, kept for the last `vertex_ids` tensor (an optimiser skins the same subset on
        every step; the gather cost a fifth of the skinning). Held by reference, so a new tensor is a new key, and by
        version, so is one changed in place."""
        cached = getattr(self, "_skin_bind_cache", None)
        if (cached is None or cached[0] is not vertex_ids or cached[1] != vertex_ids._version
                or cached[2] is not self.skin_bind):
            cached = (vertex_ids, vertex_ids._version, self.skin_bind, self.skin_bind[:, vertex_ids])
            self._skin_bind_cache = cached
        return cached[3]

    def _tree_transforms_torch(self, local: Tensor, root: Tensor, transl: Tensor) -> tuple[Tensor, Tensor]:
        """`kinematics.tree_transforms` in plain torch, level by level (any device; the tests' reference)."""
        rotations = [root[:, None]]
        heads = [transl[:, None]]
        for joints, parent_pos in zip(self._level_joints[1:], self._level_parents[1:]):
            h_parent = rotations[-1][:, parent_pos]
            offsets = self.bone_offsets[joints]
            heads.append(heads[-1][:, parent_pos] + (h_parent @ offsets[:, :, None]).squeeze(-1))
            rotations.append(h_parent @ local[:, joints - 1])
        h = torch.cat(rotations, 1)[:, self._inverse]  # (B, J, 3, 3) rotation of each bone from the zero pose
        joints_world = torch.cat(heads, 1)[:, self._inverse]  # (B, J, 3)
        g = h @ self.bind_rotations  # from the bind pose
        t = joints_world - (g @ self.bind_joints[:, :, None]).squeeze(-1)
        transforms = torch.cat([g, t[..., None]], -1)  # (B, J, 3, 4) = [G | t]
        return transforms.permute(0, 2, 1, 3).reshape(local.shape[0], 3, -1), joints_world  # (B, 3, 4 J)

    def _apply(self, fn, recurse: bool = True):  # keep the level index tensors with the buffers
        out = super()._apply(fn, recurse)
        dev = self.rest_vertices.device
        self._inverse = self._inverse.to(dev)
        self._level_joints = [t.to(dev) for t in self._level_joints]
        self._level_parents = [t.to(dev) for t in self._level_parents]
        return out
