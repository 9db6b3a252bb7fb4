"""Physical plausibility of bodies in a scene (paper §4, PSI/PLACE evaluation): non-collision and contact
scores from scene SDF values at body vertices. Used to evaluate anchors (stage 1) and whole motions.
torch is imported only by `body_sdf_values` (it poses the body).

SDF sign convention: positive in free space, negative inside solids (`scenemotion.geometry.sdf`).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from scenemotion.metrics.diversity import MetricInputError

CONTACT_THRESHOLD_M = 0.02  #: the distance variant of the contact score: a vertex within 2 cm of a surface
DEEP_PENETRATION_M = 0.05  #: a frame penetrates deeply when a vertex lies this far inside the scene
OUTSIDE_REGION = 2  #: `geometry.room` region code of samples outside the room (behind walls, under the floor)


def _sdf_values(sdf_values: Any) -> np.ndarray:
    torch = sys.modules.get("torch")  # not imported: the values cannot be a tensor
    if torch is not None and isinstance(sdf_values, torch.Tensor):
        sdf_values = sdf_values.detach().cpu().numpy()
    d = np.asarray(sdf_values, dtype=np.float64)
    if d.ndim == 1:
        d = d[None]
    if d.ndim != 2 or d.size == 0:
        raise MetricInputError(f"SDF values must be (T, V) (frames × body vertices), got shape {d.shape}")
    if np.isnan(d).any():
        raise MetricInputError("SDF values hold NaN; check the body vertices and the scene SDF")
    return d


def non_collision_per_frame(sdf_values: np.ndarray) -> np.ndarray:
    """Fraction `(T,)` of each frame's vertices with SDF ≥ 0 (not inside the scene)."""
    return (_sdf_values(sdf_values) >= 0).mean(axis=1)


def contact_per_frame(sdf_values: np.ndarray, threshold: float | None = None, count_inside: bool = False) -> np.ndarray:
    """Per-frame contact `(T,)` in {0, 1}; see `contact`."""
    d = _sdf_values(sdf_values)
    if threshold is None:
        hit = d < 0
    elif not threshold > 0:
        raise MetricInputError(f"contact threshold={threshold!r}: must be > 0 metres (or None)")
    else:
        hit = d < threshold if count_inside else np.abs(d) < threshold
    return hit.any(axis=1).astype(np.float64)


def non_collision(sdf_values: np.ndarray) -> float:
    """Non-collision score: mean over frames of the fraction of vertices with SDF ≥ 0. `sdf_values (T, V)`."""
    return float(non_collision_per_frame(sdf_values).mean())


def contact(sdf_values: np.ndarray, threshold: float | None = None, count_inside: bool = False) -> float:
    """Contact score: mean over frames of 1 if the body touches the scene, else 0. `sdf_values (T, V)`.

    `threshold=None`: the PSI/PLACE definition, a frame is in contact when any vertex has SDF < 0.
    `threshold=t` (metres, e.g. `CONTACT_THRESHOLD_M`): any vertex with |SDF| < t (within t of a surface,
    either side), or with `count_inside=True` any vertex with SDF < t (deep penetration counts too).
    """
    return float(contact_per_frame(sdf_values, threshold, count_inside).mean())


#: a vertex counts as outside the room only this far past its surface: a sole planted on a scan's noisy
#: one-sided floor (σ ≈ 5 mm) dips a few millimetres under it in most frames, a hand through a wall does not
OUTSIDE_TOLERANCE_M = 0.02


def outside_room_per_frame(regions: np.ndarray, sdf_values: np.ndarray | None = None,
                           tolerance_m: float = OUTSIDE_TOLERANCE_M) -> np.ndarray:
    """Per frame `(T,)` in {0, 1}: 1 when any vertex lies outside the room (region code 2 of
    `geometry.room`: behind a wall, under the floor, beyond the scanned area). `regions (T, V)`; with
    `sdf_values (T, V)`, only vertices more than `tolerance_m` past a surface (SDF < −tolerance) count: the
    region is the nearest voxel's, so a sole resting on a one-sided floor can take the voxel below it, while
    a vertex truly past a surface is inside the scene."""
    r = np.asarray(regions)
    if r.ndim != 2 or r.size == 0:
        raise MetricInputError(f"regions must be (T, V) (frames × body vertices), got shape {r.shape}")
    out = r == OUTSIDE_REGION
    if sdf_values is not None:
        out &= _sdf_values(sdf_values) < -tolerance_m
    return out.any(axis=1).astype(np.float64)


def outside_room(regions: np.ndarray, sdf_values: np.ndarray | None = None) -> float:
    """Share of frames with a body vertex outside the room's free space, beyond its walls or floor
    (`outside_room_per_frame`)."""
    return float(outside_room_per_frame(regions, sdf_values).mean())


def deep_penetration(sdf_values: np.ndarray, depth_m: float = DEEP_PENETRATION_M) -> float:
    """Share of frames with a vertex at least `depth_m` inside furniture, walls or the outside of the room."""
    return float((_sdf_values(sdf_values) <= -depth_m).any(axis=1).mean())


def body_sdf_values(body: Any, sdf: Any, pose: Any, global_orient: Any, transl: Any, batch: int = 256) -> np.ndarray:
    """Scene SDF `(T, V)` at the vertices of `body` posed by `pose (T, D)`, `global_orient (T, 6)`, `transl (T, 3)`.

    `sdf` is an `SDFGrid` (numpy `.query`) or a `TorchSDF` (called on torch points); frames go through the
    body in chunks of `batch`, without gradients.
    """
    import torch

    if batch < 1:
        raise MetricInputError(f"batch={batch!r}: must be >= 1")
    p, o, t = (torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a, dtype=body.dtype,
                               device=body.device) for a in (pose, global_orient, transl))
    if not (len(p) == len(o) == len(t)) or len(p) == 0:
        raise MetricInputError(f"pose, global_orient and transl must share a non-zero frame count, got "
                               f"{len(p)}, {len(o)}, {len(t)}")
    out = []
    with torch.no_grad():
        for s in range(0, len(p), batch):
            v = body(p[s:s + batch], o[s:s + batch], t[s:s + batch]).vertices
            if hasattr(sdf, "query"):
                out.append(np.asarray(sdf.query(v.cpu().numpy().astype(np.float64)), dtype=np.float64))
            else:
                out.append(sdf(v).detach().cpu().numpy().astype(np.float64))
    return np.concatenate(out, axis=0)


def body_scene_scores(body: Any, sdf: Any, pose: Any, global_orient: Any, transl: Any, batch: int = 256,
                      threshold: float = CONTACT_THRESHOLD_M) -> dict[str, float]:
    """Non-collision and both contact scores of a posed body sequence (T frames or T anchors) in a scene.

    `{"non_collision", "contact" (any SDF < 0, PSI/PLACE), "contact_within_m" (any |SDF| < threshold),
    "threshold_m"}`; inputs as `body_sdf_values`.
    """
    d = body_sdf_values(body, sdf, pose, global_orient, transl, batch)
    return {"non_collision": non_collision(d), "contact": contact(d), "contact_within_m": contact(d, threshold),
            "threshold_m": float(threshold)}
