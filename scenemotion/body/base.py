"""The `BodyModel` interface every stage poses bodies through: pose code, 6D orientation, pelvis position -> mesh.

World frame: z up, metres, right-handed. In the rest pose (identity code and orientation) the body
stands upright along +z and faces −Y (its left side at +x). The root joint is the pelvis, and
`transl` is the root's world position, so `forward(identity, identity, rest_transl)` gives the rest
mesh standing on z = 0 with the pelvis above the origin.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

import scenemotion.body.pose_code as pose_code
from scenemotion.body.parts import PartBones, contact_parts
from scenemotion.errors import BodyInputError


@dataclass(frozen=True)
class BodyOutput:
    """Posed body in the world frame: `vertices (B, V, 3)` and `joints (B, J, 3)`, metres."""

    vertices: Tensor
    joints: Tensor


class BodyModel(torch.nn.Module, abc.ABC):
    """A batched, differentiable body: `forward(pose (B, D), global_orient (B, 6), transl (B, 3)) -> BodyOutput`,
    optionally posing only `vertex_ids (K,)` of the mesh.

    Subclasses set the attributes below and implement `forward_rotmats`; buffers `faces (F, 3)`,
    `rest_vertices (V, 3)`, `rest_joints (J, 3)` and `skin_weights (V, J)` follow `.to(device)`.
    """

    name: ClassVar[str] = "body"
    topology: str
    joint_names: tuple[str, ...]  #: (J,) joint names; joint 0 is the root (pelvis)
    parents: tuple[int, ...]  #: (J,) parent joint index, -1 for the root
    bone_names: tuple[str, ...]  #: the bones of the pose code, in code order
    part_bones: PartBones  #: which joints play which role for the contact parts

    faces: Tensor
    rest_vertices: Tensor
    rest_joints: Tensor
    skin_weights: Tensor

    def __init__(self) -> None:
        super().__init__()
        self._parts: dict[str, np.ndarray] | None = None

    # ---- sizes and conventions -------------------------------------------------------------

    @property
    def pose_dim(self) -> int:
        """Length D of the pose code: 6 per bone of `bone_names`."""
        return 6 * len(self.bone_names)

    @property
    def model_id(self) -> str:
        """What the output files name this body by (`body_model`): `<name>/<topology>`; SMPL-X `smplx/<gender>`."""
        return f"{self.name}/{self.topology}"

    @property
    def num_vertices(self) -> int:
        return int(self.rest_vertices.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def dtype(self) -> torch.dtype:
        return self.rest_vertices.dtype

    @property
    def device(self) -> torch.device:
        return self.rest_vertices.device

    @property
    def rest_transl(self) -> Tensor:
        """`(3,)` root position that stands the rest pose on z = 0: the rest pelvis, above the origin."""
        return self.rest_joints[0]

    @property
    def rest_height_m(self) -> float:
        """Standing height of the rest mesh (top of the head to the soles)."""
        z = self.rest_vertices[:, 2]
        return float(z.max() - z.min())

    def identity_pose(self, batch: int = 1) -> Tensor:
        """`(batch, D)` pose code of the rest pose."""
        return pose_code.identity_code(batch, len(self.bone_names), dtype=self.dtype, device=self.device)

    def identity_orient(self, batch: int = 1) -> Tensor:
        """`(batch, 6)` orientation of an upright body facing −Y."""
        return pose_code.identity_6d(batch, dtype=self.dtype, device=self.device)

    def rest_inputs(self, batch: int = 1) -> tuple[Tensor, Tensor, Tensor]:
        """`(pose, global_orient, transl)` that reproduce the rest mesh, for `batch` bodies."""
        return self.identity_pose(batch), self.identity_orient(batch), self.rest_transl.expand(batch, 3).clone()

    # ---- posing ----------------------------------------------------------------------------

    def forward(self, pose: Tensor, global_orient: Tensor, transl: Tensor,
                vertex_ids: Tensor | None = None) -> BodyOutput:
        """Pose code `(B, D)`, 6D orientation `(B, 6)` and root position `(B, 3)` -> world-frame mesh and joints.

        `vertex_ids (K,)` (optional) poses only those vertices: `vertices` is then `(B, K, 3)`, equal to
        the full forward's `vertices[:, vertex_ids]`, and cheaper where the model can skin a subset;
        `joints` are unchanged.
        """
        self._check_inputs(pose, global_orient, transl)
        vertex_ids = self.check_vertex_ids(vertex_ids)
        local = pose_code.decode(pose.to(self.dtype))
        root = pose_code.sixd_to_rotmat(global_orient.to(self.dtype))
        return self.forward_rotmats(local, root, transl.to(self.dtype), vertex_ids=vertex_ids)

    @abc.abstractmethod
    def forward_rotmats(self, local: Tensor, root: Tensor, transl: Tensor,
                        vertex_ids: Tensor | None = None) -> BodyOutput:
        """Same as `forward` with rotation matrices: `local (B, N, 3, 3)` in `bone_names` order, `root (B, 3, 3)`."""

    def check_vertex_ids(self, vertex_ids: Tensor | None) -> Tensor | None:
        """`vertex_ids` as a `(K,)` long tensor on the body's device, checked to index this mesh (None passes)."""
        if vertex_ids is None:
            return None
        ids = torch.as_tensor(vertex_ids, device=self.device)
        if ids.dim() != 1 or ids.dtype == torch.bool or ids.is_floating_point() or ids.is_complex():
            raise BodyInputError(f"vertex_ids must be a (K,) integer tensor of vertex indices, got "
                                 f"{tuple(ids.shape)} {ids.dtype}; pass e.g. body.parts['soles']")
        if len(ids) and (int(ids.min()) < 0 or int(ids.max()) >= self.num_vertices):
            raise BodyInputError(f"vertex_ids must lie in [0, {self.num_vertices}) for {self.name} {self.topology}, "
                                 f"got [{int(ids.min())}, {int(ids.max())}]")
        return ids.long()

    def _check_inputs(self, pose: Tensor, global_orient: Tensor, transl: Tensor) -> None:
        batch = pose.shape[0] if pose.dim() == 2 else None
        if pose.dim() != 2 or pose.shape[1] != self.pose_dim:
            raise BodyInputError(f"{self.name} pose code must be (B, {self.pose_dim}), got {tuple(pose.shape)}; "
                                 "encode per-bone rotations with scenemotion.body.pose_code.encode")
        if tuple(global_orient.shape) != (batch, 6):
            raise BodyInputError(f"global_orient must be (B, 6) = ({batch}, 6) in 6D, got {tuple(global_orient.shape)}")
        if tuple(transl.shape) != (batch, 3):
            raise BodyInputError(f"transl must be (B, 3) = ({batch}, 3) metres, got {tuple(transl.shape)}")

    # ---- contact parts ---------------------------------------------------------------------

    @property
    def parts(self) -> dict[str, Tensor]:
        """Contact vertex index sets (`soles`, `left_foot`, `right_foot`, `buttocks`, `back`, `hands`)."""
        if self._parts is None:
            self._parts = contact_parts(
                self.rest_vertices.detach().cpu().double().numpy(), self.faces.cpu().numpy(),
                self.skin_weights.detach().cpu().double().numpy(), self.joint_names,
                self.rest_joints.detach().cpu().double().numpy(), self.part_bones)
        return {k: torch.as_tensor(v, dtype=torch.long, device=self.device) for k, v in self._parts.items()}

    def extra_repr(self) -> str:
        return (f"name={self.name}, topology={self.topology}, vertices={self.num_vertices}, "
                f"faces={int(self.faces.shape[0])}, joints={self.num_joints}, pose_dim={self.pose_dim}")


def carrier_mask(body: BodyModel) -> Tensor:
    """`(V,)` bool: the vertices that can carry the body — all but the hands. In these actions a hand does not
    hold a person up: a hand touching a bed's side while the feet hover is no support."""
    carries = torch.ones(body.num_vertices, dtype=torch.bool, device=body.device)
    carries[body.parts["hands"]] = False
    return carries


def posed_body(body: BodyModel, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray,
               batch: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """(joints (T, J, 3), vertices (T, V, 3)) of a motion `(T, ...)` as float32 numpy, posed `batch` frames at
    a time without gradients."""
    joints, verts = [], []
    with torch.no_grad():
        for s in range(0, len(pose), batch):
            out = body(torch.as_tensor(pose[s:s + batch], dtype=torch.float32),
                       torch.as_tensor(global_orient[s:s + batch], dtype=torch.float32),
                       torch.as_tensor(transl[s:s + batch], dtype=torch.float32))
            joints.append(out.joints.numpy()), verts.append(out.vertices.numpy())
    return np.concatenate(joints).astype(np.float32), np.concatenate(verts).astype(np.float32)
