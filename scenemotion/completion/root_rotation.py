"""Stage 3's root orientation as one rotation per frame, not as heading + heading-free parts.

The split R = Rz(yaw) · R_canonical is ill-defined for a body lying on its back (its front points up): the
corpus' sit-to-lie and lie-to-sit clips turn the yaw by up to 42° in one frame while their root turns at
most 5°, the canonical part making up the rest. Smoothing, ramping or blending the two parts separately
breaks that balance and spins the body round in a frame or two (0.8 m vertex moves were measured on a walk
onto a bed). So the completion smooths, pins and blends the whole rotation (`geodesic_ramp`), and a root
that turns faster than a person can (`MAX_ROOT_TURN_DEG` per frame, above the corpus' fastest, 9.6°) is
replaced by the shortest turn between the frames around it, at the pace of the corpus' transitions
(`limit_root_turn`).
"""

from __future__ import annotations

import numpy as np
import torch

from scenemotion.body.pose_code import axis_angle_to_rotmat, rotmat_to_6d, rotmat_to_axis_angle, sixd_to_rotmat

#: a root turning faster than this between two frames (at 30 fps, 450°/s) is a network artefact: the
#: corpus' fastest turn is 9.6° a frame (walking), its transitions' 5.3°
MAX_ROOT_TURN_DEG = 15.0
#: ... and is replaced by a turn at this pace (a lying body's feet, 1 m from the pelvis, then move 9 cm a frame)
REPAIR_TURN_DEG = 5.0


def _rotmat(orient6d: np.ndarray) -> torch.Tensor:
    return sixd_to_rotmat(torch.as_tensor(np.asarray(orient6d), dtype=torch.float64))


def _sixd(rotmat: torch.Tensor) -> np.ndarray:
    return rotmat_to_6d(rotmat).numpy().astype(np.float64)


def turn_angles(orient6d: np.ndarray) -> np.ndarray:
    """Angle (radians) the root turns between consecutive frames of `orient6d (..., M, 6)`: `(..., M − 1)`."""
    r = _rotmat(orient6d)
    rel = r[..., :-1, :, :].transpose(-1, -2) @ r[..., 1:, :, :]
    return rotmat_to_axis_angle(rel).norm(dim=-1).numpy()


def geodesic_ramp(orient6d: np.ndarray, start6d: np.ndarray, end6d: np.ndarray) -> np.ndarray:
    """`(B, M, 6)` with frame 0 turned exactly onto `start6d (B, 6)` and frame M − 1 onto `end6d (B, 6)`: the
    rotation that corrects each end is applied in full there and fades linearly (by its angle, about its
    own axis) to nothing at the other end. Correct for corrections up to 180°, unlike a linear 6D ramp."""
    r = _rotmat(orient6d)  # (B, M, 3, 3)
    m = r.shape[1]
    s = torch.linspace(0.0, 1.0, m, dtype=torch.float64)[None, :, None]
    fix0 = rotmat_to_axis_angle(_rotmat(start6d) @ r[:, 0].transpose(-1, -2))  # (B, 3), world-frame corrections
    fix1 = rotmat_to_axis_angle(_rotmat(end6d) @ r[:, -1].transpose(-1, -2))
    return _sixd(axis_angle_to_rotmat((1 - s) * fix0[:, None]) @ axis_angle_to_rotmat(s * fix1[:, None]) @ r)


def limit_root_turn(orient6d: np.ndarray, max_step_rad: float = np.radians(MAX_ROOT_TURN_DEG),
                    pace_rad: float = np.radians(REPAIR_TURN_DEG)) -> np.ndarray:
    """`(M, 6)` where no frame turns the root more than `max_step_rad` from the one before: each run of
    faster turns is replaced by the shortest rotation between the frames around it, the window widened
    until that rotation takes at most `pace_rad` per frame (or spans the whole motion). Frames outside the
    windows are unchanged."""
    out = np.array(orient6d, np.float64, copy=True)
    m = len(out)
    for _ in range(m):
        bad = np.flatnonzero(turn_angles(out) > max_step_rad)
        if not len(bad):
            break
        lo, hi = int(bad[0]), int(bad[0]) + 1  # the frames around the first too-fast turn
        r = _rotmat(out)
        while True:
            rel = rotmat_to_axis_angle(r[lo].T @ r[hi])
            if float(rel.norm()) <= pace_rad * (hi - lo) or (lo == 0 and hi == m - 1):
                break
            lo, hi = max(lo - 1, 0), min(hi + 1, m - 1)
        s = torch.linspace(0.0, 1.0, hi - lo + 1, dtype=torch.float64)[:, None]
        out[lo:hi + 1] = _sixd(r[lo][None] @ axis_angle_to_rotmat(s * rel[None]))
    return out
