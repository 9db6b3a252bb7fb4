"""Is the scene's up axis the one it was read with? Furniture stands on the floor.

A y-up export read as z-up (or a z-up file read with `--up y`) still looks like a room: its floor
becomes a wall and one wall the floor. What gives it away is gravity: every piece of furniture
touches the floor, while only some touch any one wall. So the pieces of furniture (connected
components smaller than a room, grouped when their boxes touch, so a chair's parts are one object)
are counted against the floor and against each of the four walls (the innermost large level of
faces facing into the room on each side); when one wall has clearly more of them than the floor,
that wall is the real floor. Measured on 20 procedural seeds of every kind, their scans (with and
without ceiling), the sample scenes and house regions (docs/design.md, "Up axis"): valid rooms
score at most 0.60 objects on a wall per object on the floor, sideways ones at least 1.67.
A room with fewer than `MIN_OBJECTS` objects gives no evidence and is accepted.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from scenemotion.errors import SceneError

#: set to 1 to skip the check for a scene whose up axis is known to be right
TRUST_UP_ENV = "SCENEMOTION_TRUST_UP_AXIS"
#: a wall touched by at least this many objects, and this many times the floor's count, is the floor
MIN_OBJECTS = 3
RATIO = 1.5
SHELL_M = 2.4  #: a component this large across is part of the room shell, not furniture
TOUCH_M = 0.03  #: an object's box within this of a plane touches it
_MERGE_M = 0.01  #: parts whose boxes come this close are one object
_LEVEL_M = 0.02
_FACING_COS = 0.95
#: wall sides: (axis, sign of the outward direction)
_WALLS = {"-x": (0, -1), "+x": (0, 1), "-y": (1, -1), "+y": (1, 1)}


@dataclass(frozen=True)
class UpAxisEvidence:
    """Objects touching the floor and the wall touched by the most of them."""

    objects: int
    on_floor: int
    on_wall: int
    wall: str  #: "-x", "+x", "-y" or "+y": the side of the z-up frame whose wall the most objects touch

    @property
    def sideways(self) -> bool:
        """Whether the wall, not the floor, is what the furniture stands on."""
        return self.on_wall >= MIN_OBJECTS and self.on_wall >= RATIO * max(self.on_floor, 1)


def up_axis_evidence(vertices: np.ndarray, faces: np.ndarray, floor_z: float) -> UpAxisEvidence:
    """Count the furniture objects touching the floor at `floor_z` and each wall (module docstring)."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2 * area, 1e-30)[:, None]
    lo, hi = _object_boxes(v, f, area)
    counts = {"floor": _touching(lo, hi, 2, -1, floor_z)}
    centres = tri.mean(axis=1)
    for side, (axis, sign) in _WALLS.items():
        plane = _innermost_wall(centres[:, axis], normal[:, axis], area, sign)
        counts[side] = 0 if plane is None else _touching(lo, hi, axis, sign, plane)
    wall = max(_WALLS, key=lambda side: counts[side])
    return UpAxisEvidence(objects=len(lo), on_floor=counts["floor"], on_wall=counts[wall], wall=wall)


def _object_boxes(v: np.ndarray, f: np.ndarray, area: np.ndarray, max_parts: int = 4000) -> tuple[np.ndarray, ...]:
    """Bounding boxes (lo (M, 3), hi (M, 3)) of the furniture objects: components smaller than the shell,
    grouped when their boxes come within `_MERGE_M`, each with at least 200 cm² of surface."""
    graph = sparse.coo_matrix((np.ones(2 * len(f)), (f[:, [0, 1]].ravel(), f[:, [1, 2]].ravel())),
                              shape=(len(v), len(v)))
    n, vertex_comp = connected_components(graph, directed=False)
    order = np.argsort(vertex_comp, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(vertex_comp[order])) + 1]
    lo, hi = np.minimum.reduceat(v[order], starts), np.maximum.reduceat(v[order], starts)
    comp_area = np.bincount(vertex_comp[f[:, 0]], weights=area, minlength=n)
    parts = np.flatnonzero(((hi - lo).max(axis=1) < SHELL_M) & (comp_area > 0.002))
    parts = parts[np.argsort(-comp_area[parts], kind="stable")][:max_parts]
    if not len(parts):
        return np.zeros((0, 3)), np.zeros((0, 3))
    pl, ph = lo[parts], hi[parts]
    near = np.all((pl[:, None] <= ph[None] + _MERGE_M) & (pl[None] <= ph[:, None] + _MERGE_M), axis=2)
    n_obj, obj = connected_components(sparse.csr_matrix(near), directed=False)
    olo, ohi = np.full((n_obj, 3), np.inf), np.full((n_obj, 3), -np.inf)
    np.minimum.at(olo, obj, pl)
    np.maximum.at(ohi, obj, ph)
    keep = ((ohi - olo).max(axis=1) < SHELL_M) & (np.bincount(obj, weights=comp_area[parts], minlength=n_obj) > 0.02)
    return olo[keep], ohi[keep]


def _innermost_wall(coord: np.ndarray, normal: np.ndarray, area: np.ndarray, sign: int) -> float | None:
    """Position along an axis of the outermost 2 cm level (neighbours merged) of at least 1 m² of faces on
    the `sign` side that face into the room: the wall's inner face; None when there is none."""
    inward = -sign * normal > _FACING_COS
    x, w = sign * coord[inward], area[inward]
    if w.sum() < 1.0:
        return None
    bins = np.floor((x - x.min()) / _LEVEL_M).astype(np.int64)
    per_bin = np.bincount(bins, weights=w)
    merged = per_bin + np.r_[0.0, per_bin[:-1]] + np.r_[per_bin[1:], 0.0]
    big = np.flatnonzero(merged >= 1.0)
    if not len(big):
        return None
    sel = np.abs(bins - big[-1]) <= 1
    return float(sign * np.average(x[sel], weights=w[sel]))


def _touching(lo: np.ndarray, hi: np.ndarray, axis: int, sign: int, plane: float) -> int:
    """Objects whose box reaches within TOUCH_M of the plane on its `sign` side and extends 5 cm from it."""
    if sign < 0:
        gap, reach = lo[:, axis] - plane, hi[:, axis] - plane
    else:
        gap, reach = plane - hi[:, axis], plane - lo[:, axis]
    return int(((np.abs(gap) < TOUCH_M) & (reach > 0.05)).sum())


def check_up_axis(vertices: np.ndarray, faces: np.ndarray, floor_z: float, up: str, path: str | Path) -> None:
    """Raise SceneError naming `path` and the `--up` to use when the furniture stands on a wall."""
    if os.environ.get(TRUST_UP_ENV, "") not in ("", "0"):
        return
    evidence = up_axis_evidence(vertices, faces, floor_z)
    if not evidence.sideways:
        return
    file_up = _file_axis(evidence.wall, up)
    fix = {"+y": "pass --up y", "+z": "drop --up y (the file is z-up)"}.get(
        file_up, f"rotate it so that {file_up} becomes +z (or +y, with --up y)")
    raise SceneError(path, f"read {up}-up, {evidence.on_wall} pieces of furniture stand on the {evidence.wall} wall "
                     f"and {evidence.on_floor} on the floor: the file's up axis looks like {file_up}",
                     f"{fix}, or set {TRUST_UP_ENV}=1 if the up axis is right")


def _file_axis(wall: str, up: str) -> str:
    """The input file's axis pointing away from `wall` (a side of the z-up frame the scene was read into)."""
    axis, sign = wall[1], "-" if wall[0] == "+" else "+"  # up points away from the floor
    if up == "y":  # z-up frame (x, y, z) = file (x, -z, y)
        axis, sign = {"x": ("x", sign), "y": ("z", "+" if sign == "-" else "-")}[axis]
    return sign + axis
