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
    left_hip: str = ""  #: the thigh's head (the leg IK rotates the leg about it); "" when the rig has none
    right_hip: str = ""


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


def arm_joints(joint_names: Sequence[str], parents: Sequence[int], bones: PartBones) -> list[int]:
    """Indices of the joints of both arms: each hand bone's ancestors up to (not including) the first joint the
    neck also hangs from (the spine), and everything below them (hands, fingers)."""
    names = list(joint_names)

    def ancestors(j: int) -> list[int]:
        out = []
        while j >= 0:
            out.append(j)
            j = int(parents[j])
        return out

    trunk = set(ancestors(names.index(bones.neck)))
    roots = []
    for hand in (bones.left_hand[0], bones.right_hand[0]):
        chain = [j for j in ancestors(names.index(hand)) if j not in trunk]
        roots.append(chain[-1])  # the arm's top joint (clavicle or shoulder)
    arms = set()
    for j in range(len(names)):
        if any(a in roots for a in ancestors(j)):
            arms.add(j)
    return sorted(arms)


def arm_vertices(skin_weights: np.ndarray, joint_names: Sequence[str], parents: Sequence[int],
                 bones: PartBones) -> np.ndarray:
    """Sorted indices of the vertices the arm joints (`arm_joints`) move by at least `MIN_WEIGHT`."""
    idx = arm_joints(joint_names, parents, bones)
    return np.flatnonzero(skin_weights[:, idx].sum(axis=1) >= MIN_WEIGHT).astype(np.int64)


def _descendants(roots: Sequence[int], parents: Sequence[int]) -> list[int]:
    out = []
    for j in range(len(parents)):
        k = j
        while k >= 0 and k not in roots:
            k = int(parents[k])
        if k >= 0:
            out.append(j)
    return out


def limb_vertices(skin_weights: np.ndarray, joint_names: Sequence[str], parents: Sequence[int],
                  bones: PartBones) -> dict[str, np.ndarray]:
    """Vertex ids (by `MIN_WEIGHT` of their joints' skinning) of each limb and limb end: `left_leg`,
    `right_leg` (the hip and below), `left_arm`, `right_arm` (`arm_joints`), `head` (the neck and above),
    `left_foot`, `right_foot`, `left_hand`, `right_hand` (the part bones). Empty where the rig names no
    such joint."""
    names = list(joint_names)

    def ids(joints: Sequence[int]) -> np.ndarray:
        if not len(joints):
            return np.zeros(0, np.int64)
        return np.flatnonzero(skin_weights[:, list(joints)].sum(axis=1) >= MIN_WEIGHT).astype(np.int64)

    arms = set(arm_joints(joint_names, parents, bones))
    out = {}
    for side in ("left", "right"):
        hip = getattr(bones, f"{side}_hip")
        out[f"{side}_leg"] = ids(_descendants([names.index(hip)], parents) if hip else [])
        hand = names.index(getattr(bones, f"{side}_hand")[0])
        top = hand
        while int(parents[top]) in arms:
            top = int(parents[top])
        out[f"{side}_arm"] = ids(_descendants([top], parents))
        out[f"{side}_foot"] = ids([names.index(n) for n in getattr(bones, f"{side}_foot")])
        out[f"{side}_hand"] = ids([names.index(n) for n in getattr(bones, f"{side}_hand")])
    out["head"] = ids(_descendants([names.index(bones.neck)], parents))
    return out

