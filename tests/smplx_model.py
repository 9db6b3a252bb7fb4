"""A fabricated SMPL-X model file (the npz layout `smplx.SMPLX` reads, random values; no SMPL-X data is shipped
or downloaded), optionally with a human-like skeleton so that retargeting onto it can be measured."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
                 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
                 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53]

#: rest positions (SMPL-X frame: y up, front +z, metres) of the 22 body joints of an adult in a T-pose,
#: rounded from the SMPL/SMPL-X neutral template's joints (approximate: written from memory of the
#: published template, not copied from licensed files)
HUMAN_BODY_JOINTS = np.array([
    [0.000, -0.350, 0.020], [0.060, -0.440, 0.010], [-0.060, -0.440, 0.010], [0.000, -0.250, -0.010],
    [0.110, -0.820, 0.010], [-0.110, -0.820, 0.010], [0.000, -0.110, 0.010], [0.080, -1.220, -0.030],
    [-0.080, -1.220, -0.030], [0.000, -0.050, 0.020], [0.120, -1.280, 0.090], [-0.120, -1.280, 0.090],
    [0.000, 0.160, -0.020], [0.070, 0.070, 0.000], [-0.070, 0.070, 0.000], [0.000, 0.250, 0.030],
    [0.170, 0.100, -0.010], [-0.170, 0.100, -0.010], [0.430, 0.080, -0.030], [-0.430, 0.080, -0.030],
    [0.690, 0.090, -0.020], [-0.690, 0.090, -0.020]])


def _human_joints() -> np.ndarray:
    """(55, 3): the body joints above, jaw and eyes at the head, finger joints in rows past each wrist."""
    joints = np.zeros((len(SMPLX_PARENTS), 3))
    joints[:22] = HUMAN_BODY_JOINTS
    joints[22] = joints[15] + [0.0, -0.03, 0.06]  # jaw
    joints[23:25] = joints[15] + [[0.03, 0.05, 0.08], [-0.03, 0.05, 0.08]]  # eyes
    for wrist, start, sign in ((20, 25, 1.0), (21, 40, -1.0)):
        for f in range(5):  # index, middle, pinky, ring, thumb: three joints each
            for k in range(3):
                joints[start + 3 * f + k] = joints[wrist] + [sign * (0.09 + 0.03 * k), 0.0, 0.02 * (2 - f)]
    return joints


#: body segments of the blocky human: (joint the block moves with, from, to (joint index or offset), half-width m)
_SEGMENTS = ((0, 0, 3, 0.13), (3, 3, 6, 0.12), (6, 6, 9, 0.12), (9, 9, 12, 0.13), (12, 12, 15, 0.05),
             (15, 15, (0.0, 0.2, 0.0), 0.09), (1, 1, 4, 0.07), (2, 2, 5, 0.07), (4, 4, 7, 0.05), (5, 5, 8, 0.05),
             (7, 7, 10, 0.04), (8, 8, 11, 0.04), (13, 13, 16, 0.04), (14, 14, 17, 0.04), (16, 16, 18, 0.045),
             (17, 17, 19, 0.045), (18, 18, 20, 0.035), (19, 19, 21, 0.035), (20, 20, (0.12, 0.0, 0.0), 0.03),
             (21, 21, (-0.12, 0.0, 0.0), 0.03))


def _blocky_human(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, owning joint per vertex): one axis-aligned box (outward faces) around each segment."""
    import trimesh

    verts, faces, owner = [], [], []
    for bone, a, b, r in _SEGMENTS:
        p, q = joints[a], joints[a] + np.asarray(b) if isinstance(b, tuple) else joints[b]
        lo, hi = np.minimum(p, q) - r, np.maximum(p, q) + r
        if bone in (7, 8):  # feet: from under the heel to the toes
            lo[1] = min(lo[1], joints[10][1] - 0.04)
        box = trimesh.creation.box(bounds=[lo, hi])
        faces.append(box.faces + sum(len(v) for v in verts))
        verts.append(box.vertices), owner.append(np.full(len(box.vertices), bone))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)


def fabricate_smplx_npz(path: Path, seed: int = 0, n_vert: int = 10475, n_face: int = 20908,
                        human_skeleton: bool = False) -> Path:
    """Write a file in the SMPL-X npz layout with random values; with `human_skeleton` its joint regressor
    picks vertices placed at `_human_joints()` (the rest skeleton of an adult) and its mesh is a blocky
    human (a box per body segment, rigidly skinned to it; the other vertices sit unused at the pelvis),
    so that contact parts, placement and retargeting measures mean something on it."""
    rng = np.random.default_rng(seed)
    joints = len(SMPLX_PARENTS)
    weights = rng.random((n_vert, joints)) ** 8
    v_template = rng.uniform([-0.5, -1.2, -0.2], [0.5, 0.6, 0.2], (n_vert, 3))
    regressor = rng.random((joints, n_vert))
    regressor /= regressor.sum(1, keepdims=True)
    faces = rng.integers(0, n_vert, (n_face, 3))
    if human_skeleton:
        skeleton = _human_joints()
        box_v, box_f, owner = _blocky_human(skeleton)
        v_template[:] = skeleton[0]
        v_template[:joints], v_template[joints:joints + len(box_v)] = skeleton, box_v
        regressor = np.eye(joints, n_vert)
        weights = np.zeros((n_vert, joints))
        weights[:, 0] = 1.0
        weights[joints:joints + len(box_v)] = np.eye(joints)[owner]
        faces = box_f + joints
        n_face = len(faces)
    np.savez(path,
             v_template=v_template.astype(np.float32),
             f=faces.astype(np.uint32),
             shapedirs=rng.normal(0, 1e-2, (n_vert, 3, 20)).astype(np.float32),
             posedirs=rng.normal(0, 1e-3, (n_vert, 3, 9 * (joints - 1))).astype(np.float32),
             J_regressor=regressor.astype(np.float32),
             kintree_table=np.stack([np.array(SMPLX_PARENTS) % 2**32, np.arange(joints)]).astype(np.int64),
             weights=(weights / weights.sum(1, keepdims=True)).astype(np.float32),
             hands_componentsl=rng.normal(size=(45, 45)), hands_componentsr=rng.normal(size=(45, 45)),
             hands_meanl=rng.normal(0, 0.2, 45), hands_meanr=rng.normal(0, 0.2, 45),
             lmk_faces_idx=rng.integers(0, n_face, 51), lmk_bary_coords=rng.dirichlet(np.ones(3), 51))
    return path
