"""Polyline helpers of planned paths: resampling at equal arc length and smoothing that stays on the
walkable floor. Used by the planner (`planning.plan`) and by the corpus' walking paths."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from scenemotion.geometry.floor import FloorMaps


def resample(polyline: np.ndarray, step_m: float) -> np.ndarray:
    """The polyline (P, 2) resampled at equal arc length `step_m` (end points kept)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0:
        return polyline[:1].copy()
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, polyline[:, k]) for k in range(2)], axis=1)


def smooth_on_walkable(floor: FloorMaps, polyline: np.ndarray, smooth_m: float, step_m: float) -> np.ndarray:
    """Gaussian-smooth the polyline (P, 2) over `smooth_m` with ends fixed, resampled every `step_m`; the
    smoothing is halved until every sample is walkable."""
    dense = resample(polyline, step_m)
    sigma = smooth_m / step_m
    while sigma >= 0.5:
        smooth = np.stack([ndimage.gaussian_filter1d(dense[:, k], sigma, mode="nearest") for k in range(2)], axis=1)
        # blend back to the exact ends over one smoothing width
        ramp = np.clip(np.minimum(np.arange(len(dense)), np.arange(len(dense))[::-1]) / (2 * sigma), 0, 1)[:, None]
        smooth = ramp * smooth + (1 - ramp) * dense
        if on_walkable(floor, smooth).all():
            return resample(smooth, step_m)
        sigma /= 2
    return dense


def on_walkable(floor: FloorMaps, xy: np.ndarray) -> np.ndarray:
    """Whether each point (N, 2) lies on a walkable cell."""
    ij = floor.cell_of(xy)
    inside = (ij >= 0).all(axis=1) & (ij < np.array(floor.walkable.shape)).all(axis=1)
    out = np.zeros(len(xy), dtype=bool)
    out[inside] = floor.walkable[ij[inside, 0], ij[inside, 1]]
    return out
