"""The room's free space: which samples of the SDF grid a person standing in the room could reach, and the
signed distance field that is negative everywhere else — behind walls, under the floor, above the ceiling,
inside furniture, and outside the scanned area — whether the mesh has thick closed walls or is a one-sided,
holed scan shell (docs/design.md, "Preprocessing → the room's free space").

The method, on the grid of unsigned distances `d` to the mesh:

1. *Domain*: columns with a scanned surface somewhere below them (the room's footprint; gaps up to the
   sealing diameter closed), from the floor level up. Beyond a doorway into unscanned space, past the
   outer walls, there is nothing below: those columns are never free.
2. *Probe core*: samples farther than `r = seal_holes_m / 2` (+ a fifth of a voxel) from every surface,
   outside the closed solids the winding number finds. A ball of radius r fits there; it cannot pass an
   opening narrower than 2r, so holes up to `seal_holes_m` in walls and floors do not connect the room to
   what is behind them.
3. *Reached*: the core components (26-connected) that contain a core sample above the largest walkable
   region of the floor.
4. *Free space*: every sample within `r + voxel` of a reached core sample that the core sample sees (the
   segment between them crosses no surface), inside the domain and outside closed solids: the space the
   probe ball sweeps, down to the surfaces it touches.
5. *Regions*: free (0); outside (2): not free, not inside a closed solid, and in a column with nothing
   scanned below, under the floor level or above a ceiling (the first surface seen from above, when it is
   higher than a person), plus the
   one sample up to the surface that bounds it; solid (1): the rest — inside furniture and walls, and
   pockets the probe cannot enter (inside a bottomless sofa or a bed whose back the scanner did not see,
   a sealed box).
6. *SDF*: free samples `+min(d, e − v/2)`, the others `−min(d, e − v/2)`, with `e` the distance to the
   nearest sample of the other kind that lies away from every surface (`d` > half a voxel diagonal):
   exact mesh distance at real surfaces, half a voxel at the open boundaries of the free space (a
   doorway into nothing, the floor's edge). A sample outside the free space reads at least minus its
   distance to the nearest free sample less a voxel: past the middle of a thick wall and outside the
   building the field keeps falling from the room outward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy import ndimage

from scenemotion.errors import NoFloorError
from scenemotion.geometry.sdf import GridSpec

FREE, SOLID, OUTSIDE = 0, 1, 2
REGION_NAMES = {FREE: "free", SOLID: "solid", OUTSIDE: "outside"}
_RAY_CHUNK = 1 << 20


@dataclass(frozen=True)
class RoomSpace:
    """Per-sample regions (nx, ny, nz) uint8 (FREE, SOLID, OUTSIDE) and how they were found."""

    region: np.ndarray
    probe_radius_m: float
    stats: dict[str, float]

    @property
    def free(self) -> np.ndarray:
        return self.region == FREE


def probe_radius(seal_holes_m: float, voxel_m: float) -> float:
    """Radius of the ball that cannot pass an opening of `seal_holes_m` (a fifth of a voxel to spare)."""
    return 0.5 * seal_holes_m + 0.2 * voxel_m


def footprint(support: np.ndarray, seal_holes_m: float, cell_m: float) -> np.ndarray:
    """Columns (nx, ny) with a surface below, with gaps up to `seal_holes_m` across filled (closing)."""
    radius = int(np.ceil(0.5 * seal_holes_m / cell_m))
    if radius < 1 or not support.any():
        return support.copy()
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    disk = xx ** 2 + yy ** 2 <= radius ** 2
    padded = np.pad(support, radius, constant_values=False)
    closed = ndimage.binary_erosion(ndimage.binary_dilation(padded, disk), disk, border_value=1)
    return closed[radius:-radius, radius:-radius] | support


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a 2-D mask (all False when empty)."""
    labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
    if n == 0:
        return np.zeros_like(mask)
    sizes = np.bincount(labels.ravel())[1:]
    return labels == 1 + int(np.argmax(sizes))


def _visible_from(points: np.ndarray, centres: np.ndarray, scene: o3d.t.geometry.RaycastingScene) -> np.ndarray:
    """Whether the segment from each centre (N, 3) to its point (N, 3) crosses no surface."""
    ok = np.ones(len(points), dtype=bool)
    for start in range(0, len(points), _RAY_CHUNK):
        p, c = points[start:start + _RAY_CHUNK], centres[start:start + _RAY_CHUNK]
        delta = p - c
        length = np.linalg.norm(delta, axis=1)
        direction = delta / np.maximum(length, 1e-12)[:, None]
        rays = np.concatenate([c, direction], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        ok[start:start + len(p)] = ~(t < length - 1e-4)
    return ok


def room_space(dist: np.ndarray, inside: np.ndarray, spec: GridSpec, top_z: np.ndarray, walkable: np.ndarray,
               floor_z: float, scene: o3d.t.geometry.RaycastingScene, seal_holes_m: float, step_m: float,
               body_height_m: float, floor_tolerance_m: float, path: str = "<scene>") -> RoomSpace:
    """The free space of the room (module docstring) on `spec`.

    `dist (nx, ny, nz)`: unsigned distance to the mesh; `inside`: samples inside closed solids (winding
    number); `top_z (nx, ny)`: the first surface seen from above each column (NaN: nothing below it, the
    column is outside the scanned footprint); `walkable (nx, ny)`: the floor cells a body
    cylinder fits on (from the winding-number SDF); `scene`: the mesh's raycasting scene."""
    v = spec.voxel_m
    zs = spec.axis(2)
    r = probe_radius(seal_holes_m, v)
    foot = footprint(np.isfinite(top_z), seal_holes_m, v)
    above_floor = zs >= floor_z - floor_tolerance_m
    domain = foot[:, :, None] & above_floor[None, None, :]
    core = (dist > r) & ~inside & domain
    seed_cells = largest_component(walkable & foot)
    band = (zs >= floor_z + step_m) & (zs <= floor_z + body_height_m)
    seeds = core & seed_cells[:, :, None] & band[None, None, :]
    if not seeds.any():
        raise NoFloorError(path, "no free space above the walkable floor: every sample there lies within "
                           f"{r:.2f} m of a surface", "is the up axis right (try --up y), or is the room "
                           "smaller than a person?")
    labels, _ = ndimage.label(core, structure=np.ones((3, 3, 3)))
    keep = np.unique(labels[seeds])
    reached = np.isin(labels, keep[keep > 0])
    del labels
    gap, nearest = ndimage.distance_transform_edt(~reached, sampling=v, return_indices=True)
    candidate = (gap <= r + v) & domain & ~inside
    # a candidate may lie behind a surface from the core sample that reaches it: check the segment
    check = candidate & ~reached & (dist < gap)
    idx = np.flatnonzero(check)
    if len(idx):
        ijk = np.stack(np.unravel_index(idx, dist.shape), axis=1)
        cijk = np.stack([nearest[d].ravel()[idx] for d in range(3)], axis=1)
        to_world = lambda a: spec.origin + v * a  # noqa: E731
        seen = _visible_from(to_world(ijk), to_world(cijk), scene)
        flat = candidate.reshape(-1)
        flat[idx[~seen]] = False
    del nearest, gap
    free = candidate
    region = np.full(dist.shape, SOLID, dtype=np.uint8)
    region[free] = FREE
    # outside: not free, not inside a closed solid, and in a column with nothing scanned below it, under the
    # floor level or above a ceiling (the first surface from above, higher than a person); then one sample
    # further, up to the surface that bounds it. The rest of what is not free is solid: furniture, walls,
    # enclosed pockets.
    open_nonfree = ~free & ~inside
    ceiling = np.where(np.isfinite(top_z) & (top_z > floor_z + body_height_m), top_z, np.inf)  # not a table top
    above_top = zs[None, None, :] > ceiling[:, :, None] + 0.5 * v
    outside = open_nonfree & (~foot[:, :, None] | ~above_floor[None, None, :] | above_top)
    outside |= ndimage.binary_dilation(outside, structure=np.ones((3, 3, 3))) & open_nonfree
    region[outside] = OUTSIDE
    stats = {"probe_radius_m": round(r, 4), "free_fraction": round(float(free.mean()), 4),
             "outside_fraction": round(float((region == OUTSIDE).mean()), 4),
             "footprint_m2": round(float(foot.sum()) * v * v, 3),
             "seed_cells": int(seed_cells.sum()), "segments_checked": int(len(idx))}
    return RoomSpace(region=region, probe_radius_m=r, stats=stats)


def room_sdf(dist: np.ndarray, free: np.ndarray, voxel_m: float) -> np.ndarray:
    """Signed distance (nx, ny, nz) float32, positive in the free space (module docstring, step 6).

    Free samples: the mesh distance, or the distance to the free space's open boundary (less half a voxel)
    where that is nearer. The other samples: the same, or their distance to the nearest free sample less
    a voxel where that is larger — past the middle of a thick wall and outside the building the depth keeps
    growing instead of falling back to the distance to a wall's far face, which would pull a hand that
    went in on through the wall."""
    away = dist > 0.5 * np.sqrt(3.0) * voxel_m
    half = np.float32(0.5 * voxel_m)
    out = dist.astype(np.float32).copy()
    for side, other in ((free, ~free & away), (~free, free & away)):
        if not other.any() or not side.any():
            continue
        e = ndimage.distance_transform_edt(~other, sampling=voxel_m).astype(np.float32) - half
        out[side] = np.minimum(out[side], e[side])
    if free.any() and (~free).any():
        # the nearest free sample lies within a voxel of the free space's boundary: its distance less a voxel
        # is a lower bound of the depth, which grows past a wall's far face instead of falling back to zero
        to_free = ndimage.distance_transform_edt(~free, sampling=voxel_m).astype(np.float32) - np.float32(voxel_m)
        nonfree = ~free
        out[nonfree] = np.maximum(out[nonfree], to_free[nonfree])
    return np.where(free, out, -out).astype(np.float32)
