"""Forward kinematics of a joint tree and the skinning transforms, fused into one compiled pass with a hand-written
backward (an `autograd.Function`), for the CPU.

The motion optimisation poses hundreds of frames a step; through autograd the tree's 13 levels cost ~25 small
tensor operations each way (3×3 products, gathers, their index-put backwards), 15–22 ms of a 45–50 ms step, almost
all of it per-operation overhead (docs/performance.md). Here a frame's whole tree is one loop in numba, forward
and backward, the 6D codes' Gram–Schmidt included (`pose_transforms`). `AnnyBody._tree_transforms_torch` is the
same computation in plain torch: the path for other devices (or `AnnyBody.compiled_kinematics = False`), and the
reference the tests compare against.

Convention (Anny's `local-ref`): bone `j` (joint `j`, parent `p`) has `H_j = H_p L_j` and
`head_j = head_p + H_p offset_j`; the root has `H_0 = root`, `head_0 = transl`. The skinning transform of joint
`j` from the bind pose is `G_j = H_j B_j` with `t_j = head_j - G_j bind_joint_j`, written as the rows `[G | t]`
of the linear-blend GEMM: `rows[b, i, 4 j + k]` (i the output coordinate, k over the 3 columns of G and t).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor

EPS = 1e-8  #: as `pose_code.sixd_to_rotmat`: a column's norm is clamped to at least this


@numba.njit(cache=True)
def _forward(local, root, transl, order, parent, offsets, bind_rot, bind_joints, rot, heads, rows):
    """Fill `rot (B, J, 3, 3)`, `heads (B, J, 3)` and `rows (B, 3, 4 J)` from `local (B, J-1, 3, 3)`."""
    n_frames, n_joints = rot.shape[0], rot.shape[1]
    for b in range(n_frames):
        for r in range(3):
            heads[b, 0, r] = transl[b, r]
            for c in range(3):
                rot[b, 0, r, c] = root[b, r, c]
        for q in range(1, n_joints):
            j = order[q]
            p = parent[j]
            for r in range(3):
                h = heads[b, p, r]
                for k in range(3):
                    h += rot[b, p, r, k] * offsets[j, k]
                heads[b, j, r] = h
                for c in range(3):
                    s = 0.0
                    for k in range(3):
                        s += rot[b, p, r, k] * local[b, j - 1, k, c]
                    rot[b, j, r, c] = s
        for j in range(n_joints):
            for r in range(3):
                t = heads[b, j, r]
                for c in range(3):
                    g = 0.0
                    for k in range(3):
                        g += rot[b, j, r, k] * bind_rot[j, k, c]
                    rows[b, r, 4 * j + c] = g
                    t -= g * bind_joints[j, c]
                rows[b, r, 4 * j + 3] = t


@numba.njit(cache=True)
def _backward(local, rot, order, parent, offsets, bind_rot, bind_joints, g_rows, g_heads,
              g_local, g_root, g_transl):
    """Gradients of `local`, `root`, `transl` from those of `rows` and `heads` (the forward's outputs)."""
    n_frames, n_joints = rot.shape[0], rot.shape[1]
    g_rot = np.empty((n_joints, 3, 3), rot.dtype)
    g_pos = np.empty((n_joints, 3), rot.dtype)
    for b in range(n_frames):
        # through rows: G = H B, t = head - G bind_joint
        for j in range(n_joints):
            for r in range(3):
                gt = g_rows[b, r, 4 * j + 3]
                g_pos[j, r] = g_heads[b, j, r] + gt
                g_g0 = g_rows[b, r, 4 * j + 0] - gt * bind_joints[j, 0]
                g_g1 = g_rows[b, r, 4 * j + 1] - gt * bind_joints[j, 1]
                g_g2 = g_rows[b, r, 4 * j + 2] - gt * bind_joints[j, 2]
                for k in range(3):  # dH[r, k] = sum_c dG[r, c] B[k, c]
                    g_rot[j, r, k] = g_g0 * bind_rot[j, k, 0] + g_g1 * bind_rot[j, k, 1] + g_g2 * bind_rot[j, k, 2]
        # through the tree, children before parents
        for q in range(n_joints - 1, 0, -1):
            j = order[q]
            p = parent[j]
            for k in range(3):
                for c in range(3):  # dL[k, c] = sum_r H_p[r, k] dH_j[r, c]
                    s = 0.0
                    for r in range(3):
                        s += rot[b, p, r, k] * g_rot[j, r, c]
                    g_local[b, j - 1, k, c] = s
            for r in range(3):
                for k in range(3):  # dH_p[r, k] += sum_c dH_j[r, c] L[k, c] + dhead_j[r] offset[k]
                    s = g_pos[j, r] * offsets[j, k]
                    for c in range(3):
                        s += g_rot[j, r, c] * local[b, j - 1, k, c]
                    g_rot[p, r, k] += s
                g_pos[p, r] += g_pos[j, r]
        for r in range(3):
            g_transl[b, r] = g_pos[0, r]
            for c in range(3):
                g_root[b, r, c] = g_rot[0, r, c]


def _tree_forward(tree: "JointTree", local: np.ndarray, root: np.ndarray,
                  transl: np.ndarray) -> tuple[np.ndarray, Tensor, Tensor]:
    """`_forward` on numpy inputs of one dtype: the world rotations `(B, J, 3, 3)` (kept for the backward), the
    heads `(B, J, 3)` and the skinning rows `(B, 3, 4 J)`."""
    n_frames, n_joints = local.shape[0], len(tree.parent)
    dtype = torch.from_numpy(local).dtype
    rot = np.empty((n_frames, n_joints, 3, 3), local.dtype)
    heads = torch.empty(n_frames, n_joints, 3, dtype=dtype)
    rows = torch.empty(n_frames, 3, 4 * n_joints, dtype=dtype)
    _forward(local, root, transl, tree.order, tree.parent, *tree.arrays(dtype), rot, heads.numpy(), rows.numpy())
    return rot, heads, rows


def _tree_backward(tree: "JointTree", local: np.ndarray, rot: np.ndarray, g_rows: Tensor | None,
                   g_heads: Tensor | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_backward`: the gradients of the bone rotations, the root and the root position (numpy) from those of
    the rows and heads `_tree_forward` made (None: zero)."""
    n_frames, n_joints = rot.shape[0], rot.shape[1]
    dtype = torch.from_numpy(rot).dtype
    g_rows = torch.zeros(n_frames, 3, 4 * n_joints, dtype=dtype) if g_rows is None else g_rows
    g_heads = torch.zeros(n_frames, n_joints, 3, dtype=dtype) if g_heads is None else g_heads
    g_local = np.empty_like(local)
    g_root = np.empty((n_frames, 3, 3), rot.dtype)
    g_transl = np.empty((n_frames, 3), rot.dtype)
    _backward(local, rot, tree.order, tree.parent, *tree.arrays(dtype), g_rows.to(dtype).contiguous().numpy(),
              g_heads.to(dtype).contiguous().numpy(), g_local, g_root, g_transl)
    return g_local, g_root, g_transl


class TreeTransforms(torch.autograd.Function):
    """`(rows (B, 3, 4 J), heads (B, J, 3))` of `tree_transforms`, differentiable in `local`, `root`, `transl`."""

    @staticmethod
    def forward(ctx, local: Tensor, root: Tensor, transl: Tensor, tree: "JointTree"):
        local_np = local.detach().contiguous().numpy()
        rot, heads, rows = _tree_forward(tree, local_np, root.detach().contiguous().numpy(),
                                         transl.detach().contiguous().numpy())
        ctx.saved = (tree, local_np, rot)
        return rows, heads

    @staticmethod
    def backward(ctx, g_rows: Tensor | None, g_heads: Tensor | None):
        tree, local, rot = ctx.saved
        grads = _tree_backward(tree, local, rot, g_rows, g_heads)
        return (*(torch.from_numpy(g) for g in grads), None)


@numba.njit(cache=True)
def _gram_schmidt(a, out):
    """`out (3, 3)` = `pose_code.sixd_to_rotmat` of one 6D code `a (6,)`: columns b1, b2, b1 × b2."""
    n1 = max(np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]), EPS)
    b10, b11, b12 = a[0] / n1, a[1] / n1, a[2] / n1
    d = b10 * a[3] + b11 * a[4] + b12 * a[5]
    u0, u1, u2 = a[3] - d * b10, a[4] - d * b11, a[5] - d * b12
    n2 = max(np.sqrt(u0 * u0 + u1 * u1 + u2 * u2), EPS)
    b20, b21, b22 = u0 / n2, u1 / n2, u2 / n2
    out[0, 0], out[1, 0], out[2, 0] = b10, b11, b12
    out[0, 1], out[1, 1], out[2, 1] = b20, b21, b22
    out[0, 2] = b11 * b22 - b12 * b21
    out[1, 2] = b12 * b20 - b10 * b22
    out[2, 2] = b10 * b21 - b11 * b20


@numba.njit(cache=True)
def _gram_schmidt_backward(a, g, out):
    """`out (6,)`: the gradient of one 6D code `a` from the gradient `g (3, 3)` of its rotation matrix."""
    raw1 = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    n1 = max(raw1, EPS)
    p0, p1, p2 = a[0] / n1, a[1] / n1, a[2] / n1  # b1
    d = p0 * a[3] + p1 * a[4] + p2 * a[5]
    u0, u1, u2 = a[3] - d * p0, a[4] - d * p1, a[5] - d * p2
    raw2 = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    n2 = max(raw2, EPS)
    q0, q1, q2 = u0 / n2, u1 / n2, u2 / n2  # b2
    c0, c1, c2 = g[0, 2], g[1, 2], g[2, 2]  # gradient of b3 = b1 x b2
    e0 = g[0, 0] + q1 * c2 - q2 * c1  # gradient of b1
    e1 = g[1, 0] + q2 * c0 - q0 * c2
    e2 = g[2, 0] + q0 * c1 - q1 * c0
    f0 = g[0, 1] + c1 * p2 - c2 * p1  # gradient of b2
    f1 = g[1, 1] + c2 * p0 - c0 * p2
    f2 = g[2, 1] + c0 * p1 - c1 * p0
    # b2 = u / max(|u|, eps)
    qf = (q0 * f0 + q1 * f1 + q2 * f2) if raw2 > EPS else 0.0
    w0, w1, w2 = (f0 - q0 * qf) / n2, (f1 - q1 * qf) / n2, (f2 - q2 * qf) / n2  # gradient of u
    # u = a2 - (b1 . a2) b1
    wp = w0 * p0 + w1 * p1 + w2 * p2
    out[3], out[4], out[5] = w0 - p0 * wp, w1 - p1 * wp, w2 - p2 * wp
    e0 -= a[3] * wp + d * w0
    e1 -= a[4] * wp + d * w1
    e2 -= a[5] * wp + d * w2
    # b1 = a1 / max(|a1|, eps)
    pe = (p0 * e0 + p1 * e1 + p2 * e2) if raw1 > EPS else 0.0
    out[0], out[1], out[2] = (e0 - p0 * pe) / n1, (e1 - p1 * pe) / n1, (e2 - p2 * pe) / n1


@numba.njit(cache=True)
def _codes_to_rotations(sixd, root6, local, root):
    """`local (B, N, 3, 3)` and `root (B, 3, 3)` from pose codes `sixd (B, N, 6)` and `root6 (B, 6)`."""
    for b in range(sixd.shape[0]):
        _gram_schmidt(root6[b], root[b])
        for n in range(sixd.shape[1]):
            _gram_schmidt(sixd[b, n], local[b, n])


@numba.njit(cache=True)
def _codes_backward(sixd, root6, g_local, g_root, g_sixd, g_root6):
    """Gradients of the codes from those of the rotations `_codes_to_rotations` made of them."""
    for b in range(sixd.shape[0]):
        _gram_schmidt_backward(root6[b], g_root[b], g_root6[b])
        for n in range(sixd.shape[1]):
            _gram_schmidt_backward(sixd[b, n], g_local[b, n], g_sixd[b, n])


class PoseTransforms(torch.autograd.Function):
    """`tree_transforms` from 6D codes (the pose code `(B, 6 (J-1))` and root `(B, 6)`), Gram–Schmidt included."""

    @staticmethod
    def forward(ctx, pose: Tensor, orient: Tensor, transl: Tensor, tree: "JointTree"):
        n_frames, n_bones = pose.shape[0], len(tree.parent) - 1
        sixd = pose.detach().contiguous().numpy().reshape(n_frames, n_bones, 6)
        root6 = orient.detach().contiguous().numpy()
        local = np.empty((n_frames, n_bones, 3, 3), sixd.dtype)
        root = np.empty((n_frames, 3, 3), sixd.dtype)
        _codes_to_rotations(sixd, root6, local, root)
        rot, heads, rows = _tree_forward(tree, local, root, transl.detach().contiguous().numpy())
        ctx.saved = (tree, sixd, root6, local, rot)
        return rows, heads

    @staticmethod
    def backward(ctx, g_rows: Tensor | None, g_heads: Tensor | None):
        tree, sixd, root6, local, rot = ctx.saved
        g_local, g_root, g_transl = _tree_backward(tree, local, rot, g_rows, g_heads)
        g_sixd, g_root6 = np.empty_like(sixd), np.empty_like(root6)
        _codes_backward(sixd, root6, g_local, g_root, g_sixd, g_root6)
        return (torch.from_numpy(g_sixd.reshape(len(sixd), -1)), torch.from_numpy(g_root6),
                torch.from_numpy(g_transl), None)


class JointTree:
    """A joint tree's constants for `tree_transforms`: an order with parents before children (the body's
    `kinematic_levels` flattened), parents, bone offsets `(J, 3)`, the bind rotations `(J, 3, 3)` and bind joints
    `(J, 3)`, as numpy arrays of one dtype."""

    def __init__(self, parents: tuple[int, ...], order: list[int], offsets: Tensor, bind_rotations: Tensor,
                 bind_joints: Tensor) -> None:
        if sorted(order) != list(range(len(parents))) or order[0] != 0 or any(
                order.index(parents[j]) >= order.index(j) for j in order[1:]):
            raise ValueError("order must list every joint once, the root (joint 0) first and parents before children")
        self.order = np.asarray(order, dtype=np.int64)
        self.parent = np.asarray([0, *parents[1:]], dtype=np.int64)
        self.constants: dict[torch.dtype, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._source = (offsets.detach().cpu(), bind_rotations.detach().cpu(), bind_joints.detach().cpu())

    def arrays(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offsets, bind rotations and bind joints as contiguous numpy arrays of `dtype` (cached per dtype)."""
        if dtype not in self.constants:
            self.constants[dtype] = tuple(np.ascontiguousarray(x.to(dtype).numpy()) for x in self._source)
        return self.constants[dtype]


def tree_transforms(tree: JointTree, local: Tensor, root: Tensor, transl: Tensor) -> tuple[Tensor, Tensor]:
    """Skinning rows `(B, 3, 4 J)` and joint positions `(B, J, 3)` of `local (B, J-1, 3, 3)` bone rotations
    (bone `j - 1` turns joint `j`), `root (B, 3, 3)`, `transl (B, 3)`: compiled on the CPU, differentiable."""
    return TreeTransforms.apply(local, root.to(local.dtype), transl.to(local.dtype), tree)


def pose_transforms(tree: JointTree, pose: Tensor, orient: Tensor, transl: Tensor) -> tuple[Tensor, Tensor]:
    """`tree_transforms` of a pose code `(B, 6 (J-1))` and a 6D root orientation `(B, 6)` (decoded by
    Gram–Schmidt as `pose_code.decode`), fused into the same compiled pass: skinning rows and joint positions."""
    return PoseTransforms.apply(pose, orient.to(pose.dtype), transl.to(pose.dtype), tree)
