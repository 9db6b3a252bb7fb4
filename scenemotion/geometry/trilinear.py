"""The SDF grid's trilinear lookup compiled with numba: one point (`sdf_and_gradient`, inlined into the
optimisation's compiled scene terms) and many points in one loop (`trilinear_points`, behind `SDFGrid.query`).

Inside the grid: trilinear in the eight samples around the point. Outside: the value at the point clamped to the
grid, continued by the distance to the grid box with that value's sign (the room's SDF is negative at its border,
outside the room, and keeps falling away from it). The gradient is the interpolant's; along an axis the point
lies off, the clamp has none, and the distance term adds its own. A body's worth of vertices is ~7M points per
sample: one pass here reads them once, where numpy's version made six temporary copies of them.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy")
def grid_axis(p, origin, voxel, n):
    """Along one axis: the grid coordinate clamped to the grid, its cell, the fraction, whether the point lies
    on the grid (else the clamp has no gradient) and the metres it lies off it."""
    u = (p - origin) / voxel
    uc = min(max(u, 0.0), n - 1.0)
    i = min(int(np.floor(uc)), n - 2)
    return i, uc - i, 1.0 if (u >= 0.0 and u <= n - 1.0) else 0.0, (u - uc) * voxel


@numba.njit(cache=True, error_model="numpy")
def sdf_and_gradient(values, origin, voxel, px, py, pz):
    """The lookup at one point `(px, py, pz)` of the grid `values (nx, ny, nz)` (first sample at `origin`,
    spacing `voxel`): the value and its gradient (d/dx, d/dy, d/dz)."""
    nx, ny, nz = values.shape
    i, fx, in_x, ox = grid_axis(px, origin[0], voxel, nx)
    j, fy, in_y, oy = grid_axis(py, origin[1], voxel, ny)
    k, fz, in_z, oz = grid_axis(pz, origin[2], voxel, nz)
    # float64 arithmetic on float32 samples (numba's float() of a float32 stays float32; np.float64 converts)
    c000, c001 = np.float64(values[i, j, k]), np.float64(values[i, j, k + 1])
    c010, c011 = np.float64(values[i, j + 1, k]), np.float64(values[i, j + 1, k + 1])
    c100, c101 = np.float64(values[i + 1, j, k]), np.float64(values[i + 1, j, k + 1])
    c110, c111 = np.float64(values[i + 1, j + 1, k]), np.float64(values[i + 1, j + 1, k + 1])
    c00 = c000 + (c001 - c000) * fz
    c01 = c010 + (c011 - c010) * fz
    c10 = c100 + (c101 - c100) * fz
    c11 = c110 + (c111 - c110) * fz
    c0 = c00 + (c01 - c00) * fy
    c1 = c10 + (c11 - c10) * fy
    value = c0 + (c1 - c0) * fx
    gx = (c1 - c0) * in_x / voxel
    gy = ((1.0 - fx) * (c01 - c00) + fx * (c11 - c10)) * in_y / voxel
    e0 = (1.0 - fy) * (c001 - c000) + fy * (c011 - c010)
    e1 = (1.0 - fy) * (c101 - c100) + fy * (c111 - c110)
    gz = ((1.0 - fx) * e0 + fx * e1) * in_z / voxel
    away_sq = ox * ox + oy * oy + oz * oz
    if away_sq > 0.0:
        away = np.sqrt(max(away_sq, 1e-20))
        sign = -1.0 if value < 0.0 else 1.0
        value += sign * away
        gx += sign * ox / away
        gy += sign * oy / away
        gz += sign * oz / away
    return value, gx, gy, gz


@numba.njit(cache=True, error_model="numpy")
def trilinear_points(values, origin, voxel, points, out, grad, want_grad):
    """The lookup at every point of `points (N, 3)` into `out (N,)` float64, and with `want_grad` the gradients
    into `grad (N, 3)`."""
    for n in range(points.shape[0]):
        value, gx, gy, gz = sdf_and_gradient(values, origin, voxel, np.float64(points[n, 0]),
                                             np.float64(points[n, 1]), np.float64(points[n, 2]))
        out[n] = value
        if want_grad:
            grad[n, 0], grad[n, 1], grad[n, 2] = gx, gy, gz
