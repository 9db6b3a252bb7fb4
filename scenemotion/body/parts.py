"""Contact parts as vertex index sets, for POSA-style placement, foot contact and penetration losses.

Parts are derived from skinning weights (which bones move a vertex) and the rest pose's normals and
heights, never from hand-picked vertex ids, so the same rules give the same regions on every topology
(Anny low-res and full) and on SMPL-X. Rest pose: z up, soles on z = 0, facing −Y (the back is +Y).

| part | rule |
|---|---|
| `left_foot`, `right_foot` | foot-bone weight ≥ ½, normal down (n_z < −0.5), within 2 cm of the foot's lowest point |
| `soles` | both feet |
| `buttocks` | pelvis/thigh weight ≥ ½, behind the pelvis, facing back (n_y > 0.3) or down (n_z < −0.5), mid-thigh up |
| `back` | spine-bone weight ≥ ½, facing back (n_y > 0.5), between 5 cm above the pelvis joint and the neck |
| `hands` | hand-bone weight ≥ ½ (the whole hand: palms, backs and fingers) |
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

PART_NAMES: tuple[str, ...] = ("soles", "left_foot", "right_foot", "buttocks", "back", "hands")

SOLE_BAND_M = 0.02  #: sole vertices lie within this of the foot's lowest point
MIN_WEIGHT = 0.5  #: a vertex belongs to a bone group when the group's skinning weights sum to this


@dataclass(frozen=True)
class PartBones:
    """The joints of a rig that play each role in the part rules (names as in `BodyModel.joint_names`)."""

    left_foot: tuple[str, ...]
    right_foot: tuple[str, ...]
    left_hand: tuple[str, ...]
    right_hand: tuple[str, ...]
    seat: tuple[str, ...]  #: pelvis and thigh bones: buttocks and the back of the thighs
    back: tuple[str, ...]  #: spine bones
    pelvis: str
    left_knee: str
    right_knee: str
    neck: str


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals `(V, 3)` of a triangle mesh (outward for an outward-wound mesh)."""
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.maximum(norm, 1e-12)


def _group_weight(skin_weights: np.ndarray, joint_names: Sequence[str], group: Sequence[str]) -> np.ndarray:
    missing = [name for name in group if name not in joint_names]
    if missing:
        raise KeyError(f"part bones {missing} are not joints of this body")
    idx = [joint_names.index(name) for name in group]
    return skin_weights[:, idx].sum(axis=1)


def contact_parts(rest_vertices: np.ndarray, faces: np.ndarray, skin_weights: np.ndarray,
                  joint_names: Sequence[str], rest_joints: np.ndarray, bones: PartBones) -> dict[str, np.ndarray]:
    """Sorted vertex indices `(n,)` of each part in `PART_NAMES`.

    From the rest mesh `(V, 3)` and `faces`, skinning weights `(V, J)` and rest joints `(J, 3)`.
    """
    joint_names = list(joint_names)
    v = rest_vertices
    n = vertex_normals(v, faces)
    z = v[:, 2]

    def weight(group: Sequence[str]) -> np.ndarray:
        return _group_weight(skin_weights, joint_names, group) >= MIN_WEIGHT

    def joint(name: str) -> np.ndarray:
        return rest_joints[joint_names.index(name)]

    parts: dict[str, np.ndarray] = {}
    for side in ("left", "right"):
        foot = weight(getattr(bones, f"{side}_foot"))
        lowest = z[foot].min() if foot.any() else 0.0
        parts[f"{side}_foot"] = np.flatnonzero(foot & (n[:, 2] < -0.5) & (z <= lowest + SOLE_BAND_M))
    parts["soles"] = np.union1d(parts["left_foot"], parts["right_foot"])

    pelvis_y, pelvis_z = joint(bones.pelvis)[1:]
    knee_z = 0.5 * (joint(bones.left_knee)[2] + joint(bones.right_knee)[2])
    mid_thigh_z = 0.5 * (knee_z + pelvis_z)
    seat = weight(bones.seat) & ((n[:, 1] > 0.3) | (n[:, 2] < -0.5))
    parts["buttocks"] = np.flatnonzero(seat & (v[:, 1] > pelvis_y) & (z >= mid_thigh_z) & (z <= pelvis_z))

    neck_z = joint(bones.neck)[2]
    back = weight(bones.back) & (n[:, 1] > 0.5) & (z >= pelvis_z + 0.05) & (z <= neck_z)
    parts["back"] = np.flatnonzero(back)

    hands = weight(bones.left_hand + bones.right_hand)
    parts["hands"] = np.flatnonzero(hands)
    return {k: parts[k].astype(np.int64) for k in PART_NAMES}
