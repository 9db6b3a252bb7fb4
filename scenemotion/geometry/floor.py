"""Floor level, ground and surface height maps, and the walkability grid.

Second step of preprocessing. The 2-D maps share the SDF grid's x/y samples, so cell (i, j) of a
map is column (i, j) of the SDF. A cell is walkable when it has floor below and a vertical cylinder
standing for a body (radius `body_radius_m`, from `step_m` to `body_height_m` above the ground)
touches nothing. A column is an obstacle when any of its voxels in that height band is inside a
solid or within half a voxel diagonal of a surface; the clearance of a cell is the horizontal
distance to the nearest obstacle column (Euclidean distance transform) less half a cell, so the
test `clearance > body_radius_m` errs on the side of blocked by at most one cell.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy import ndimage

from scenemotion.config import PreprocessConfig
from scenemotion.errors import NoFloorError
from scenemotion.geometry.sdf import SDFGrid, raycasting_scene

#: an upward face has a normal within ~18° of +z
_UP_COS = 0.95
#: the floor must cover at least this much area
MIN_FLOOR_AREA_M2 = 1.0
_BIN_M = 0.02


@dataclass(frozen=True)
class FloorMaps:
    """Per-column maps on the SDF grid's (x, y) samples; NaN where no surface was found."""

    origin_xy: np.ndarray  # (2,) world x, y of cell (0, 0)
    cell_m: float
    floor_z: float  #: the floor level: lowest upward surface with at least MIN_FLOOR_AREA_M2
    ground_z: np.ndarray  # (nx, ny) float32: ground height below the body cylinder's start
    surface_z: np.ndarray  # (nx, ny) float32: first surface seen looking down from surface_top_m
    clearance: np.ndarray  # (nx, ny) float32: horizontal distance to the nearest obstacle column
    walkable: np.ndarray  # (nx, ny) bool

    @property
    def walkable_area_m2(self) -> float:
        return float(self.walkable.sum()) * self.cell_m**2

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Nearest cell indices (..., 2) of world points (..., 2)."""
        return np.rint((np.asarray(xy) - self.origin_xy) / self.cell_m).astype(np.int64)

    def center_of(self, ij: np.ndarray) -> np.ndarray:
        """World x, y (..., 2) of cell indices (..., 2)."""
        return self.origin_xy + self.cell_m * np.asarray(ij, dtype=np.float64)


def detect_floor_z(vertices: np.ndarray, faces: np.ndarray, path: str | Path = "<scene>") -> float:
    """Height of the lowest upward-facing horizontal surface that covers at least 1 m².

    Area-weighted histogram of upward face heights (2 cm bins, neighbours merged), so that small
    noise below the floor of a scan or the top of a rug does not count as the floor.
    """
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    ok = area2 > 0
    normal_z = np.zeros(len(faces))
    normal_z[ok] = cross[ok, 2] / area2[ok]
    up = normal_z > _UP_COS
    if not up.any():
        raise NoFloorError(path, "no upward-facing horizontal surface",
                           "is the up axis right (try --up y) and do face normals point into the room?")
    z = tri[up, :, 2].mean(axis=1)
    area = 0.5 * area2[up]
    lo = z.min()
    bins = np.floor((z - lo) / _BIN_M).astype(np.int64)
    per_bin = np.bincount(bins, weights=area)
    merged = per_bin + np.concatenate([[0.0], per_bin[:-1]]) + np.concatenate([per_bin[1:], [0.0]])
    big = np.flatnonzero(merged >= MIN_FLOOR_AREA_M2)
    if len(big) == 0:
        raise NoFloorError(path, f"no horizontal surface of at least {MIN_FLOOR_AREA_M2:g} m² faces up "
                           f"(largest: {merged.max():.2f} m²)", "is the up axis right (try --up y)?")
    first = big[0]
    # the floor is the area-weighted height of the bins merged around the first big one
    sel = np.abs(bins - first) <= 1
    return float(np.average(z[sel], weights=area[sel]))


def cast_down(scene: o3d.t.geometry.RaycastingScene, xs: np.ndarray, ys: np.ndarray,
              from_z: float) -> np.ndarray:
    """Height (nx, ny) of the first surface below `from_z` over each (x, y) sample; NaN where none."""
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    rays = np.zeros(gx.shape + (6,), dtype=np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2] = gx, gy, from_z
    rays[..., 5] = -1.0
    t = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))["t_hit"].numpy().reshape(gx.shape)
    return np.where(np.isfinite(t), from_z - t, np.nan).astype(np.float32)


def compute_floor_maps(vertices: np.ndarray, faces: np.ndarray, sdf: SDFGrid, config: PreprocessConfig,
                       path: str | Path = "<scene>") -> FloorMaps:
    """Floor level, ground/surface maps, body clearance and walkability on the SDF's (x, y) grid."""
    floor_z = detect_floor_z(vertices, faces, path)
    spec = sdf.spec
    xs, ys, zs = spec.axis(0), spec.axis(1), spec.axis(2)
    scene = raycasting_scene(vertices, faces)
    ground = cast_down(scene, xs, ys, floor_z + config.step_m)
    ground = np.where(np.abs(ground - floor_z) <= config.floor_tolerance_m, ground, np.nan).astype(np.float32)
    surface = cast_down(scene, xs, ys, floor_z + config.surface_top_m)
    clearance = body_clearance(sdf.values, zs, spec.voxel_m, ground, floor_z, config)
    walkable = np.isfinite(ground) & (clearance > config.body_radius_m)
    return FloorMaps(origin_xy=spec.origin[:2].copy(), cell_m=spec.voxel_m, floor_z=floor_z, ground_z=ground,
                     surface_z=surface, clearance=clearance, walkable=walkable)


def body_clearance(sdf_values: np.ndarray, zs: np.ndarray, voxel_m: float, ground_z: np.ndarray, floor_z: float,
                   config: PreprocessConfig) -> np.ndarray:
    """Horizontal distance (nx, ny) from each column to the nearest obstacle in the body's height band."""
    base = np.where(np.isfinite(ground_z), ground_z, floor_z)[..., None]
    in_band = (zs >= base + config.step_m) & (zs <= base + config.body_height_m)
    touching = sdf_values <= 0.5 * np.sqrt(3.0) * voxel_m
    obstacle = (in_band & touching).any(axis=-1)
    if not obstacle.any():
        return np.full(obstacle.shape, np.inf, dtype=np.float32)
    dist = ndimage.distance_transform_edt(~obstacle, sampling=voxel_m)
    return np.maximum(dist - 0.5 * voxel_m, 0.0).astype(np.float32)
