"""Optional SMPL-X body behind the same `BodyModel` interface, for users who bring their own licensed model files.

Uses the PyPI `smplx` package (`SMPLXLayer`, rotation-matrix inputs); scenemotion ships and downloads
no SMPL-X data. SMPL-X is y-up and faces +z; we rotate it by +90° about x (`SMPLX_TO_WORLD`) so it
is z-up and faces −Y like every body here. The pose code is the 21 SMPL-X body joints (`pose_dim`
126), each rotation expressed in our world-aligned axes (`C R_smplx C^T`), so a code means the same
motion as on Anny's corresponding bones. Hands take SMPL-X's mean hand pose (as in the paper); jaw,
eyes and expression stay neutral; `betas` default to the mean shape.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch
from torch import Tensor

import scenemotion.body.pose_code as pose_code
from scenemotion.body.base import BodyModel, BodyOutput
from scenemotion.body.parts import PartBones
from scenemotion.errors import BodyModelError

#: rotation from the SMPL-X frame (y up, front +z) to ours (z up, front −Y): +90° about x
SMPLX_TO_WORLD = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
NUM_SKELETON_JOINTS = 55  #: SMPL-X joints with a parent (body, jaw, eyes, fingers); landmarks are dropped
NUM_BODY_JOINTS = 21

_FINGERS = ("index", "middle", "pinky", "ring", "thumb")
SMPLX_PART_BONES = PartBones(
    left_foot=("left_ankle", "left_foot"), right_foot=("right_ankle", "right_foot"),
    left_hand=("left_wrist", *(f"left_{f}{k}" for f in _FINGERS for k in (1, 2, 3))),
    right_hand=("right_wrist", *(f"right_{f}{k}" for f in _FINGERS for k in (1, 2, 3))),
    seat=("pelvis", "left_hip", "right_hip"),
    back=("spine1", "spine2", "spine3"),
    pelvis="pelvis", left_knee="left_knee", right_knee="right_knee", neck="neck",
    left_hip="left_hip", right_hip="right_hip",
)


def resolve_model_file(model_path: str | Path, gender: str = "neutral") -> Path:
    """The SMPL-X file: `model_path` itself, or `SMPLX_<GENDER>.npz|.pkl` in it or in its `smplx/` folder."""
    path = Path(model_path).expanduser()
    if path.is_file():
        return path
    names = [f"SMPLX_{gender.upper()}.{ext}" for ext in ("npz", "pkl")]
    tried = [folder / name for folder in (path, path / "smplx") for name in names]
    for candidate in tried:
        if candidate.is_file():
            return candidate
    raise BodyModelError(f"{path}: no SMPL-X model file (looked for {', '.join(str(t) for t in tried)}); "
                         "download SMPL-X from https://smpl-x.is.tue.mpg.de under its licence and pass its path")


class SMPLXBody(BodyModel):
    """SMPL-X from the user's `model_path` (file or folder); `gender` picks `SMPLX_<GENDER>` in a folder."""

    name = "smplx"

    def __init__(self, model_path: str | Path, gender: str = "neutral", betas: Tensor | None = None,
                 num_betas: int = 10, mean_hands: bool = True, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        try:
            import smplx
            from smplx.joint_names import JOINT_NAMES
        except ImportError as exc:
            raise BodyModelError("the SMPL-X adapter needs the `smplx` package: pip install smplx==0.1.28") from exc
        path = resolve_model_file(model_path, gender)
        try:
            self.layer = smplx.SMPLXLayer(model_path=str(path), gender=gender, num_betas=num_betas, use_pca=False,
                                          flat_hand_mean=not mean_hands, ext=path.suffix.lstrip("."), dtype=dtype)
        except (KeyError, ValueError, OSError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as exc:
            raise BodyModelError(f"{path}: not a readable SMPL-X model ({type(exc).__name__}: {exc}); "
                                 "use the SMPLX_<GENDER>.npz of the official release") from exc
        self.layer.requires_grad_(False)
        self.topology = "smplx"
        self.gender = gender
        self.model_file = str(path)
        self.joint_names = tuple(JOINT_NAMES[:NUM_SKELETON_JOINTS])
        self.parents = tuple([-1] + [int(p) for p in self.layer.parents[1:NUM_SKELETON_JOINTS]])
        self.bone_names = tuple(JOINT_NAMES[1:1 + NUM_BODY_JOINTS])
        self.part_bones = SMPLX_PART_BONES

        n_betas = self.layer.num_betas
        betas = torch.zeros(1, n_betas, dtype=dtype) if betas is None else torch.as_tensor(betas, dtype=dtype)
        self.register_buffer("betas", betas.reshape(1, n_betas), persistent=False)
        c = SMPLX_TO_WORLD.to(dtype)
        self.register_buffer("to_world", c, persistent=False)
        hands = [pose_code.axis_angle_to_rotmat(m.reshape(15, 3).to(dtype))
                 for m in (self.layer.left_hand_mean, self.layer.right_hand_mean)]
        self.register_buffer("left_hand_rotmats", hands[0], persistent=False)
        self.register_buffer("right_hand_rotmats", hands[1], persistent=False)
        self.register_buffer("faces", self.layer.faces_tensor.long(), persistent=False)
        self.register_buffer("skin_weights", self.layer.lbs_weights[:, :NUM_SKELETON_JOINTS].to(dtype),
                             persistent=False)

        with torch.no_grad():  # the pelvis in SMPL-X's own frame, for converting its `transl`
            pelvis = self.layer(betas=self.betas).joints[0, 0]
        self.register_buffer("smplx_pelvis", pelvis, persistent=False)
        # the rest pose (identity code) standing on z = 0 with the pelvis above the origin
        self.register_buffer("rest_vertices", torch.zeros(self.layer.get_num_verts(), 3, dtype=dtype),
                             persistent=False)
        self.register_buffer("rest_joints", torch.zeros(NUM_SKELETON_JOINTS, 3, dtype=dtype), persistent=False)
        with torch.no_grad():
            eye = torch.eye(3, dtype=dtype)
            zero = self.forward_rotmats(eye.expand(1, NUM_BODY_JOINTS, 3, 3), eye[None], torch.zeros(1, 3, dtype=dtype))
            lift = torch.tensor([0.0, 0.0, -float(zero.vertices[0, :, 2].min())], dtype=dtype)
            self.rest_vertices = zero.vertices[0] + lift
            self.rest_joints = zero.joints[0] + lift
        self.to(device)

    @property
    def model_id(self) -> str:
        """`smplx/<gender>`: the mesh is one topology, the gender picks the model file."""
        return f"smplx/{self.gender}"

    def forward_rotmats(self, local: Tensor, root: Tensor, transl: Tensor,
                        vertex_ids: Tensor | None = None) -> BodyOutput:
        """SMPL-X LBS (with its pose correctives) in SMPL-X's frame, then rotated to ours and placed by the pelvis.

        `vertex_ids (K,)` selects vertices after the full skinning (`smplx` skins the whole mesh).
        """
        vertex_ids = self.check_vertex_ids(vertex_ids)
        batch = local.shape[0]
        c = self.to_world
        body_pose = c.T @ local @ c  # our world-aligned axes -> SMPL-X axes
        global_orient = c.T @ root @ c
        out = self.layer(
            betas=self.betas.expand(batch, -1), global_orient=global_orient, body_pose=body_pose,
            left_hand_pose=self.left_hand_rotmats.expand(batch, -1, -1, -1),
            right_hand_pose=self.right_hand_rotmats.expand(batch, -1, -1, -1))
        joints = out.joints[:, :NUM_SKELETON_JOINTS]
        pelvis = joints[:, :1]
        verts = out.vertices if vertex_ids is None else out.vertices[:, vertex_ids]
        vertices = (verts - pelvis) @ c.T + transl[:, None]
        joints = (joints - pelvis) @ c.T + transl[:, None]
        return BodyOutput(vertices=vertices, joints=joints)

    def from_smplx_params(self, global_orient: Tensor, body_pose: Tensor,
                          transl: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """SMPL-X parameters in its y-up frame (axis-angle `(B, 3)`, `(B, 63)`, `transl (B, 3)`) -> our inputs."""
        batch, c = global_orient.shape[0], self.to_world.to(global_orient.dtype)
        local = pose_code.axis_angle_to_rotmat(body_pose.reshape(batch, NUM_BODY_JOINTS, 3))
        root = pose_code.axis_angle_to_rotmat(global_orient)
        smplx_transl = torch.zeros(batch, 3, dtype=global_orient.dtype) if transl is None else transl
        pelvis_world = (self.smplx_pelvis.to(global_orient.dtype) + smplx_transl) @ c.T
        return pose_code.encode(c @ local @ c.T), pose_code.rotmat_to_6d(c @ root @ c.T), pelvis_world

    def to_smplx_params(self, pose: Tensor, global_orient: Tensor, transl: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Inverse of `from_smplx_params`: -> SMPL-X `(global_orient (B, 3), body_pose (B, 63), transl (B, 3))`."""
        c = self.to_world.to(pose.dtype)
        local = c.T @ pose_code.decode(pose) @ c
        root = c.T @ pose_code.sixd_to_rotmat(global_orient) @ c
        smplx_transl = transl @ c - self.smplx_pelvis.to(pose.dtype)
        return (pose_code.rotmat_to_axis_angle(root), pose_code.rotmat_to_axis_angle(local).reshape(pose.shape[0], -1),
                smplx_transl)
