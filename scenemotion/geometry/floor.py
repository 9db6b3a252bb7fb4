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

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy import ndimage

from scenemotion.config import PreprocessConfig
from scenemotion.errors import NoFloorError
from scenemotion.geometry.sdf import GridSpec, SDFGrid, raycasting_scene
from scenemotion.geometry.up_axis import check_up_axis

log = logging.getLogger(__name__)

#: an upward face has a normal within ~18° of +z
_UP_COS = 0.95
#: the floor must cover at least this much area
MIN_FLOOR_AREA_M2 = 1.0
_BIN_M = 0.02
#: the floor lies near the bottom of the scene: at most this far above its lowest point, or this fraction
#: of its height (noise and fixtures below a scan's floor, terrain under a house)
FLOOR_NEAR_BOTTOM_M = 0.5
FLOOR_NEAR_BOTTOM_FRACTION = 0.25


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


def _lowest_big_level(z: np.ndarray, area: np.ndarray) -> tuple[float | None, float]:
    """Area-weighted height of the lowest 2 cm level (neighbours merged) covering MIN_FLOOR_AREA_M2, or None;
    and the largest level's area."""
    if not len(z):
        return None, 0.0
    bins = np.floor((z - z.min()) / _BIN_M).astype(np.int64)
    per_bin = np.bincount(bins, weights=area)
    merged = per_bin + np.concatenate([[0.0], per_bin[:-1]]) + np.concatenate([per_bin[1:], [0.0]])
    big = np.flatnonzero(merged >= MIN_FLOOR_AREA_M2)
    if len(big) == 0:
        return None, float(merged.max())
    sel = np.abs(bins - big[0]) <= 1  # the bins merged around the first big one
    return float(np.average(z[sel], weights=area[sel])), float(merged.max())


def detect_floor_z(vertices: np.ndarray, faces: np.ndarray, path: str | Path = "<scene>") -> float:
    """Height of the lowest upward-facing horizontal surface that covers at least 1 m².

    Area-weighted histogram of upward face heights (2 cm bins, neighbours merged), so that small
    noise below the floor of a scan or the top of a rug does not count as the floor. A scan whose faces
    all turn away from the room has no such surface: then the lowest horizontal surface of either
    orientation is the floor (a closed mesh always has an upward one, the top of its floor).
    """
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    ok = area2 > 0
    normal_z = np.zeros(len(faces))
    normal_z[ok] = cross[ok, 2] / area2[ok]
    z_all, area_all = tri[:, :, 2].mean(axis=1), 0.5 * area2
    up = normal_z > _UP_COS
    floor_z, largest = _lowest_big_level(z_all[up], area_all[up])
    if floor_z is None:
        level = np.abs(normal_z) > _UP_COS
        floor_z, _ = _lowest_big_level(z_all[level], area_all[level])
        if floor_z is not None:
            log.warning("%s: no upward-facing floor; taking the lowest horizontal surface at %.3f m (faces turned "
                        "away from the room?)", path, floor_z)
    if floor_z is None:
        if not (up | (np.abs(normal_z) > _UP_COS)).any():
            raise NoFloorError(path, "no horizontal surface", "is the up axis right (try --up y)?")
        raise NoFloorError(path, f"no horizontal surface of at least {MIN_FLOOR_AREA_M2:g} m² faces up "
                           f"(largest: {largest:.2f} m²)", "is the up axis right (try --up y)?")
    bottom, height = float(tri[:, :, 2].min()), float(np.ptp(tri[:, :, 2]))
    if floor_z - bottom > max(FLOOR_NEAR_BOTTOM_M, FLOOR_NEAR_BOTTOM_FRACTION * height):
        raise NoFloorError(path, f"the lowest upward surface of at least {MIN_FLOOR_AREA_M2:g} m² is at "
                           f"{floor_z:.2f} m, {floor_z - bottom:.2f} m above the bottom of the scene (wall or "
                           "furniture tops, not a floor)", "add the floor to the mesh, or check the up axis (--up y)")
    return floor_z


def cast_down(scene: o3d.t.geometry.RaycastingScene, xs: np.ndarray, ys: np.ndarray,
              from_z: float) -> np.ndarray:
    """Height (nx, ny) of the first surface below `from_z` over each (x, y) sample; NaN where none."""
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    rays = np.zeros(gx.shape + (6,), dtype=np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2] = gx, gy, from_z
    rays[..., 5] = -1.0
    t = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))["t_hit"].numpy().reshape(gx.shape)
    return np.where(np.isfinite(t), from_z - t, np.nan).astype(np.float32)


@dataclass(frozen=True)
class FloorSurfaces:
    """What the mesh itself says about the floor, per column of the grid (before any SDF is known)."""

    floor_z: float
    ground_z: np.ndarray  # (nx, ny) float32, NaN where no floor-level surface lies under the body cylinder
    surface_z: np.ndarray  # (nx, ny) float32, first surface seen looking down from surface_top_m
    top_z: np.ndarray  # (nx, ny) float32, first surface seen from above the grid (a ceiling, a roof); NaN: none

    @property
    def support(self) -> np.ndarray:
        """(nx, ny) bool: some surface lies below the column (the scanned footprint)."""
        return np.isfinite(self.top_z)


def fill_small_gaps(ground: np.ndarray, gap_m: float, cell_m: float) -> np.ndarray:
    """The ground map with holes narrower than `gap_m` filled from the nearest ground cell (a scan's floor
    has small holes; a body stands over them)."""
    has = np.isfinite(ground)
    radius = int(np.ceil(0.5 * gap_m / cell_m))
    if radius < 1 or has.all() or not has.any():
        return ground
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    disk = xx ** 2 + yy ** 2 <= radius ** 2
    padded = np.pad(has, radius, constant_values=False)
    closed = ndimage.binary_erosion(ndimage.binary_dilation(padded, disk), disk, border_value=1)
    fill = closed[radius:-radius, radius:-radius] & ~has
    if not fill.any():
        return ground
    _, (ii, jj) = ndimage.distance_transform_edt(~has, return_indices=True)
    out = ground.copy()
    out[fill] = ground[ii[fill], jj[fill]]
    return out


def floor_surfaces(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec, config: PreprocessConfig,
                   scene: o3d.t.geometry.RaycastingScene, path: str | Path = "<scene>") -> FloorSurfaces:
    """Floor level, ground and surface height maps and the scanned footprint on the grid's (x, y) samples;
    a scene whose furniture stands on a wall (read with the wrong up axis) is refused first."""
    floor_z = detect_floor_z(vertices, faces, path)
    check_up_axis(vertices, faces, floor_z, config.up, path)
    xs, ys, zs = spec.axis(0), spec.axis(1), spec.axis(2)
    ground = cast_down(scene, xs, ys, floor_z + config.step_m)
    ground = np.where(np.abs(ground - floor_z) <= config.floor_tolerance_m, ground, np.nan).astype(np.float32)
    ground = fill_small_gaps(ground, config.seal_holes_m, spec.voxel_m)
    surface = cast_down(scene, xs, ys, floor_z + config.surface_top_m)
    top = cast_down(scene, xs, ys, float(zs[-1]) + spec.voxel_m)
    return FloorSurfaces(floor_z=floor_z, ground_z=ground, surface_z=surface, top_z=top)


def floor_maps(surfaces: FloorSurfaces, sdf: SDFGrid, config: PreprocessConfig) -> FloorMaps:
    """Body clearance and walkability from the SDF, with the floor surfaces: the `FloorMaps` stages read."""
    spec = sdf.spec
    clearance = body_clearance(sdf.values, spec.axis(2), spec.voxel_m, surfaces.ground_z, surfaces.floor_z, config)
    walkable = np.isfinite(surfaces.ground_z) & (clearance > config.body_radius_m)
    return FloorMaps(origin_xy=spec.origin[:2].copy(), cell_m=spec.voxel_m, floor_z=surfaces.floor_z,
                     ground_z=surfaces.ground_z, surface_z=surfaces.surface_z, clearance=clearance, walkable=walkable)


def compute_floor_maps(vertices: np.ndarray, faces: np.ndarray, sdf: SDFGrid, config: PreprocessConfig,
                       path: str | Path = "<scene>") -> FloorMaps:
    """Floor level, ground/surface maps, body clearance and walkability on the SDF's (x, y) grid."""
    scene = raycasting_scene(vertices, faces)
    return floor_maps(floor_surfaces(vertices, faces, sdf.spec, config, scene, path), sdf, config)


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
