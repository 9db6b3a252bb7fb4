"""Signed distance field of a scene on a regular grid, and fast trilinear lookups of it.

Distances are exact (open3d closest-point queries); the sign comes from libigl's fast generalized
winding number, which stays right on the non-watertight meshes that scans and furniture models
are (ray parity does not). Negative inside solids, positive in free space. Lookups come in numpy
(preprocessing, scoring) and torch (differentiable, for the optimisation stages).
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numba
import numpy as np
import open3d as o3d

from scenemotion.geometry.trilinear import trilinear_points

#: query points per open3d call: bounds peak memory on large grids (~60 MB a chunk)
_QUERY_CHUNK = 1 << 20


@dataclass(frozen=True)
class GridSpec:
    """A regular 3-D grid: sample (i, j, k) sits at `origin + voxel_m * (i, j, k)`."""

    origin: np.ndarray  # (3,) float64
    voxel_m: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, bounds: np.ndarray, voxel_m: float, pad_m: float) -> "GridSpec":
        """The grid covering `bounds` (2, 3) plus `pad_m` on every side."""
        lo = np.asarray(bounds[0], dtype=np.float64) - pad_m
        hi = np.asarray(bounds[1], dtype=np.float64) + pad_m
        shape = tuple(int(n) for n in np.ceil((hi - lo) / voxel_m).astype(int) + 1)
        return cls(origin=lo, voxel_m=float(voxel_m), shape=shape)  # type: ignore[arg-type]

    def axis(self, dim: int) -> np.ndarray:
        """Coordinates of the samples along one axis."""
        return self.origin[dim] + self.voxel_m * np.arange(self.shape[dim])

    def points(self) -> np.ndarray:
        """All sample positions, (nx * ny * nz, 3) float32, in C order of (i, j, k)."""
        xs, ys, zs = (self.axis(d).astype(np.float32) for d in range(3))
        grid = np.empty(self.shape + (3,), dtype=np.float32)
        grid[..., 0] = xs[:, None, None]
        grid[..., 1] = ys[None, :, None]
        grid[..., 2] = zs[None, None, :]
        return grid.reshape(-1, 3)


@dataclass(frozen=True)
class SDFGrid:
    """SDF samples (nx, ny, nz) float32 on `spec`, with the nearest face's index and the room region
    (`geometry.room`: 0 free, 1 solid, 2 outside the room) per sample."""

    spec: GridSpec
    values: np.ndarray  # (nx, ny, nz) float32, metres; negative outside the room's free space
    nearest_face: np.ndarray | None = None  # (nx, ny, nz) int32, for semantics
    region: np.ndarray | None = None  # (nx, ny, nz) uint8

    def query(self, points: np.ndarray) -> np.ndarray:
        """Trilinear SDF at points (..., 3) in metres; outside the grid, the boundary value continued away
        from the grid with its sign (outside the grid is outside the room: ever more negative)."""
        return trilinear(self.values, self.spec.origin, self.spec.voxel_m, points)[0]

    def region_at(self, points: np.ndarray) -> np.ndarray:
        """Region (...,) uint8 of the nearest sample to points (..., 3); outside the grid: outside (2)."""
        pts = np.asarray(points, dtype=np.float64)
        # without a region array, a sample is free where its SDF is >= 0, else solid (read per point, not per grid)
        region = self.region if self.region is not None else np.zeros((0, 0, 0), np.uint8)
        out = _nearest_region(np.ascontiguousarray(pts.reshape(-1, 3)), np.asarray(self.spec.origin, np.float64),
                              float(self.spec.voxel_m), region, self.values)
        return out.reshape(pts.shape[:-1])

    def query_with_gradient(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SDF (...,) and its spatial gradient (..., 3) at points (..., 3)."""
        return trilinear(self.values, self.spec.origin, self.spec.voxel_m, points, with_gradient=True)


def unsigned_distance_and_face(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                               scene: o3d.t.geometry.RaycastingScene | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance (N,) from each point (N, 3) to the mesh, and the index (N,) of the nearest face
    (`scene`: the mesh's raycasting scene, when the caller has built it already)."""
    scene = scene if scene is not None else raycasting_scene(vertices, faces)
    dist = np.empty(len(points), dtype=np.float32)
    face = np.empty(len(points), dtype=np.int32)
    for start in range(0, len(points), _QUERY_CHUNK):
        q = np.ascontiguousarray(points[start:start + _QUERY_CHUNK], dtype=np.float32)
        hit = scene.compute_closest_points(o3d.core.Tensor(q))
        closest = hit["points"].numpy()
        dist[start:start + len(q)] = np.linalg.norm(closest - q, axis=1)
        face[start:start + len(q)] = hit["primitive_ids"].numpy().astype(np.int32)
    return dist, face


#: samples whose winding number interpolated from the coarse grid lies this close to 1/2 are recomputed
_AMBIGUOUS_W = 0.15


def inside_on_grid(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec, dist: np.ndarray) -> np.ndarray:
    """Winding-number inside test (N,) at every sample of `spec`, computing the winding number at ~1/3 of them.

    The winding number w is evaluated at every second sample along each axis and interpolated
    (trilinearly) to the others. That is only trusted where no surface can pass through the coarse
    cell around a sample (unsigned distance `dist` above the cell's half-diagonal, so w is smooth
    there) and w is clearly away from 1/2; every other sample gets its own w. The benchmark counts
    sign errors of the result against the exact winding number.
    """
    from scipy.interpolate import RegularGridInterpolator

    shape = spec.shape
    coarse_idx = [np.unique(np.r_[np.arange(0, n, 2), n - 1]) for n in shape]
    cgrid = np.stack(np.meshgrid(*[spec.origin[d] + spec.voxel_m * coarse_idx[d] for d in range(3)],
                                 indexing="ij"), -1).reshape(-1, 3)
    w_coarse = winding_number(vertices, faces, cgrid).reshape([len(i) for i in coarse_idx])
    unsure = dist <= np.sqrt(3.0) * spec.voxel_m * 1.01
    far = np.flatnonzero(~unsure)
    w = np.empty(len(dist))
    w[far] = RegularGridInterpolator(coarse_idx, w_coarse)(np.stack(np.unravel_index(far, shape), axis=-1))
    unsure[far] = np.abs(w[far] - 0.5) < _AMBIGUOUS_W
    idx = np.flatnonzero(unsure)
    if len(idx):
        ijk = np.stack(np.unravel_index(idx, shape), axis=-1)
        # the same float32 positions as spec.points()
        pts = np.stack([spec.axis(d).astype(np.float32)[ijk[:, d]] for d in range(3)], axis=-1)
        w[idx] = winding_number(vertices, faces, pts)
    return w > 0.5


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """libigl's fast generalized winding number (N,) of the mesh at points (N, 3)."""
    return np.asarray(igl.fast_winding_number(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                                              np.asarray(points, np.float64)))


def compute_sdf(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec) -> SDFGrid:
    """The scene's SDF sampled on `spec` (exact distance, winding-number sign)."""
    points = spec.points()
    dist, face = unsigned_distance_and_face(vertices, faces, points)
    inside = inside_on_grid(vertices, faces, spec, dist)
    sdf = np.where(inside, -dist, dist).astype(np.float32)
    return SDFGrid(spec=spec, values=sdf.reshape(spec.shape), nearest_face=face.reshape(spec.shape))


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    """An open3d BVH over the mesh, for distance and ray queries."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)))
    return scene


def trilinear(values: np.ndarray, origin: np.ndarray, voxel_m: float, points: np.ndarray,
              with_gradient: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Trilinear interpolation of a (nx, ny, nz) grid at points (..., 3) (float64), and with `with_gradient` its
    gradient (..., 3).

    Points outside the grid are clamped to it and the distance to the grid box is added with the clamped
    value's sign: the room's SDF is negative at the grid's border (outside the room) and keeps growing
    in magnitude away from it; a positive border (a scene without walls) keeps growing positive.
    One compiled loop (`geometry.trilinear`).
    """
    points = np.asarray(points)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    flat = np.ascontiguousarray(points.reshape(-1, 3))
    out = np.empty(len(flat))
    grad = np.empty((len(flat), 3)) if with_gradient else np.empty((0, 3))
    trilinear_points(np.ascontiguousarray(values), np.asarray(origin, np.float64), float(voxel_m), flat, out, grad,
                     with_gradient)
    return out.reshape(points.shape[:-1]), (grad.reshape(points.shape) if with_gradient else None)


@numba.njit(cache=True)
def _nearest_region(points: np.ndarray, origin: np.ndarray, voxel_m: float, region: np.ndarray,
                    values: np.ndarray) -> np.ndarray:
    """`SDFGrid.region_at` in one loop (the numpy version's rint, bounds and gather; a sample's worth of body
    vertices is ~700k points, read twice per sample); an empty `region` reads free/solid from `values`."""
    nx, ny, nz = values.shape
    from_values = region.size == 0
    out = np.empty(len(points), np.uint8)
    for n in range(len(points)):
        i = int(np.rint((points[n, 0] - origin[0]) / voxel_m))
        j = int(np.rint((points[n, 1] - origin[1]) / voxel_m))
        k = int(np.rint((points[n, 2] - origin[2]) / voxel_m))
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            out[n] = 2
        elif from_values:
            out[n] = 0 if values[i, j, k] >= 0 else 1
        else:
            out[n] = region[i, j, k]
    return out
