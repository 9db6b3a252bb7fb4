"""Putting corpus poses on scene surfaces: contact part on the surface, nothing deeper than 2 cm.

A pose is posed at the origin, lifted so its contact part (buttocks on a seat, the lowest vertices
on a bed, soles on the floor) rests on the surface, then slid along a search direction (out of a
backrest, away from a headboard) and up in small steps, all candidates scored at once against the
scene SDF; the first that keeps every vertex within `max_penetration_m` and the part within
`contact_m` of the surface wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from scenemotion.body.base import BodyModel
from scenemotion.geometry.sdf import SDFGrid

_FK_CHUNK = 512


class Poser:
    """Numpy front-end of a body model for the corpus: local rotations in, vertices and joints out."""

    def __init__(self, body: BodyModel) -> None:
        self.body = body
        self.bone_names = tuple(body.bone_names)
        self.joint_names = tuple(body.joint_names)
        self.parts = {k: v.cpu().numpy() for k, v in body.parts.items()}
        self.rest_joints = body.rest_joints.detach().cpu().double().numpy()

    @torch.no_grad()
    def fk(self, local: np.ndarray, root: np.ndarray, transl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (T, V, 3) and joints (T, J, 3), float32, for local (T, N, 3, 3), root (T, 3, 3), transl (T, 3)."""
        verts, joints = [], []
        for s in range(0, len(local), _FK_CHUNK):
            out = self.body.forward_rotmats(torch.as_tensor(local[s:s + _FK_CHUNK], dtype=torch.float32),
                                            torch.as_tensor(root[s:s + _FK_CHUNK], dtype=torch.float32),
                                            torch.as_tensor(transl[s:s + _FK_CHUNK], dtype=torch.float32))
            verts.append(out.vertices.numpy())
            joints.append(out.joints.numpy())
        return np.concatenate(verts), np.concatenate(joints)


@dataclass(frozen=True)
class Placement:
    """A placed pose: root rotation (3, 3) and position (3,), with its measured penetration and contact gap."""

    root: np.ndarray
    transl: np.ndarray
    penetration_m: float  #: deepest vertex inside the scene (>= 0)
    contact_gap_m: float  #: distance from the contact part to the scene


def place(poser: Poser, local: np.ndarray, root: np.ndarray, part: str, target_xy: np.ndarray, surface_z: float,
          sdf: SDFGrid, search_dir: np.ndarray | None = None, search_m: float = 0.3, lift_m: float = 0.05,
          max_penetration_m: float = 0.02, contact_m: float = 0.03, gap_m: float = 0.005) -> Placement | None:
    """Place the pose so that `part`'s centroid is over `target_xy` and its lowest point at `surface_z`.

    `part` is a contact part name or "lowest" (the 5 % lowest vertices of the posed body). Returns
    None when no candidate offset satisfies both the penetration and the contact limits.
    """
    verts, _ = poser.fk(local[None], root[None], np.zeros((1, 3)))
    v0 = verts[0].astype(np.float64)
    if part == "lowest":
        idx = np.argsort(v0[:, 2])[: max(10, len(v0) // 20)]
    else:
        idx = poser.parts[part]
    base = np.array([*(np.asarray(target_xy) - v0[idx, :2].mean(0)), surface_z + gap_m - v0[idx, 2].min()])
    along = np.zeros(2) if search_dir is None else np.asarray(search_dir, dtype=np.float64)
    steps_along = np.arange(0.0, search_m + 1e-9, 0.02) if search_dir is not None else np.zeros(1)
    steps_up = np.arange(0.0, lift_m + 1e-9, 0.01)
    offsets = np.array([[*(a * along), u] for a in steps_along for u in steps_up])
    candidates = v0[None] + (base + offsets)[:, None, :]  # (K, V, 3)
    values = sdf.query(candidates)  # (K, V)
    penetration = np.maximum(-values.min(axis=1), 0.0)
    contact = np.abs(values[:, idx]).min(axis=1)
    ok = np.flatnonzero((penetration <= max_penetration_m) & (contact <= contact_m))
    if len(ok) == 0:
        return None
    k = ok[0]  # offsets are ordered by distance along, then by lift
    return Placement(root=root, transl=base + offsets[k], penetration_m=float(penetration[k]),
                     contact_gap_m=float(contact[k]))
