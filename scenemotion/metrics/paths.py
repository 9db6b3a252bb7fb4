"""Path diversity and a naturalness proxy for planned paths (paper §4, Table 2). Used to evaluate stage 2
(`scenemotion.planning`); the same definitions as `benchmarks/planning.py`.

Paths are polylines `(P, 2)` of world x, y in metres. "At fraction f" means the point at arc length
f × total length, linearly interpolated along the polyline.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from scenemotion.metrics.diversity import MetricInputError

FRACTIONS: tuple[float, ...] = (1 / 6, 1 / 3, 1 / 2, 2 / 3, 5 / 6)  #: where the paper's STD is read

ClearanceFn = Callable[[np.ndarray], np.ndarray]  #: xy (P, 2) -> clearance (P,) metres


def _polyline(xy: Any, name: str = "path") -> np.ndarray:
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 2:
        raise MetricInputError(f"{name} must be a (P, 2) polyline with P >= 1, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise MetricInputError(f"{name} holds NaN or inf; fix the planner output first")
    return a


def arclength(xy: np.ndarray) -> np.ndarray:
    """Cumulative arc length `(P,)` in metres along the polyline `xy (P, C)`, starting at 0."""
    a = np.asarray(xy, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(a, axis=0), axis=1))])


def path_length_m(xy: np.ndarray) -> float:
    """Total length of the polyline `xy (P, C)` in metres."""
    return float(arclength(_polyline(xy))[-1])


def points_at_fractions(xy: np.ndarray, fractions: Sequence[float] = FRACTIONS) -> np.ndarray:
    """Points `(len(fractions), C)` of `xy (P, C)` at those fractions of its arc length (0 = start, 1 = end)."""
    a = _polyline(xy)
    s = arclength(a)
    t = np.asarray(fractions, dtype=np.float64) * s[-1]
    return np.stack([np.interp(t, s, a[:, c]) for c in range(a.shape[1])], axis=1)


def resample_by_arclength(xy: np.ndarray, step_m: float) -> np.ndarray:
    """The polyline `xy (P, C)` resampled at equal arc-length spacing of at most `step_m`, ends kept.

    `ceil(L / step_m) + 1` (at least 2) samples, evenly spaced; a zero-length path gives its first point (1, C).
    Same rule as `scenemotion.planning.smoothing.resample`.
    """
    if not step_m > 0:
        raise MetricInputError(f"resample step_m={step_m!r}: must be > 0")
    a = _polyline(xy)
    s = arclength(a)
    if s[-1] == 0:
        return a[:1].copy()
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, a[:, c]) for c in range(a.shape[1])], axis=1)


def distances_at_fractions(paths: Sequence[np.ndarray], reference: np.ndarray,
                           fractions: Sequence[float] = FRACTIONS) -> np.ndarray:
    """`(S, len(fractions))` distances (m) between each path's point and the reference's point at each fraction."""
    if len(paths) == 0:
        raise MetricInputError("path diversity needs at least one sampled path; got an empty list")
    ref = points_at_fractions(reference, fractions)
    return np.stack([np.linalg.norm(points_at_fractions(p, fractions) - ref, axis=1) for p in paths])


def path_diversity(paths: Sequence[np.ndarray], reference: np.ndarray,
                   fractions: Sequence[float] = FRACTIONS) -> np.ndarray:
    """Paper's path STD `(len(fractions),)` in metres for sampled `paths` (each (P_s, 2)) vs `reference (P, 2)`.

    Per fraction f: the distance between each sampled path's point at f of its own arc length and the
    reference (standard-A*) path's point at f of its arc length; the population standard deviation
    (ddof = 0) of those distances over the S samples. One sample gives zeros.
    """
    return distances_at_fractions(paths, reference, fractions).std(axis=0)


def turning_deg_per_m(xy: np.ndarray, step_m: float = 0.25) -> float:
    """Total absolute heading change per metre (°/m) of `xy (P, 2)` after resampling every `step_m`.

    Resampling first means grid steps and sway shorter than `step_m` do not count. The length
    divided by is the original polyline's; a path shorter than one step turns 0.
    """
    a = _polyline(xy)
    length = arclength(a)[-1]
    d = np.diff(resample_by_arclength(a[:, :2], step_m), axis=0)
    if len(d) < 2:
        return 0.0
    head = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(head) + np.pi) % (2 * np.pi) - np.pi).sum()
    return float(np.degrees(turn) / max(length, 1e-9))


def length_ratio(xy: np.ndarray, reference: np.ndarray) -> float:
    """Length of `xy` over the length of `reference` (the standard-A* path between the same ends)."""
    ref = path_length_m(reference)
    if ref <= 0:
        raise MetricInputError("reference path has zero length; a length ratio needs distinct ends")
    return path_length_m(xy) / ref


def floor_clearance(floor: Any) -> ClearanceFn:
    """Clearance lookup on a `FloorMaps`: `floor.clearance` (m) of the cell under each point, clipped to the map."""
    shape = np.array(floor.clearance.shape)

    def clearance(xy: np.ndarray) -> np.ndarray:
        ij = np.clip(floor.cell_of(np.asarray(xy)[:, :2]), 0, shape - 1)
        return np.asarray(floor.clearance[ij[:, 0], ij[:, 1]], dtype=np.float64)

    return clearance


def sdf_clearance(sdf_query: Callable[[np.ndarray], np.ndarray], floor_z: float,
                  heights_m: Sequence[float] = (0.5, 1.0, 1.5)) -> ClearanceFn:
    """Clearance from a scene SDF (e.g. `SDFGrid.query`, points (..., 3) -> (...)): the smallest SDF over
    `heights_m` above `floor_z` at each xy. The floor itself is `heights_m[0]` away, so values are capped there."""
    hs = np.asarray(heights_m, dtype=np.float64)

    def clearance(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)[:, :2]
        pts = np.concatenate([np.repeat(xy[:, None], len(hs), 1), (floor_z + hs)[None, :, None].repeat(len(xy), 0)],
                             axis=2)
        return np.asarray(sdf_query(pts), dtype=np.float64).min(axis=1)

    return clearance


def mean_clearance(xy: np.ndarray, clearance: ClearanceFn) -> float:
    """Mean of `clearance(xy)` (m) over the vertices of `xy (P, 2)` as given (not resampled)."""
    return float(np.mean(clearance(_polyline(xy))))


def mean_distance_to_path(xy: np.ndarray, other: np.ndarray, step_m: float = 0.05) -> float:
    """Mean distance (m) from the points of `xy` to the nearest point of `other`, both resampled every `step_m`."""
    from scipy.spatial import cKDTree

    return float(cKDTree(resample_by_arclength(other, step_m)).query(resample_by_arclength(xy, step_m))[0].mean())


def naturalness(xy: np.ndarray, reference: np.ndarray | None = None, clearance: ClearanceFn | None = None,
                step_m: float = 0.25) -> dict[str, float]:
    """Naturalness proxy of one path `xy (P, 2)` (our stand-in for the paper's user study).

    `turning_deg_per_m` (at `step_m` resampling), `length_m`, and when given: `length_ratio` over
    `reference`, `clearance_m` = `mean_clearance(xy, clearance)`.
    """
    out = {"turning_deg_per_m": turning_deg_per_m(xy, step_m), "length_m": path_length_m(xy)}
    if reference is not None:
        out["length_ratio"] = length_ratio(xy, reference)
    if clearance is not None:
        out["clearance_m"] = mean_clearance(xy, clearance)
    return out
