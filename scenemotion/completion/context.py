"""Scene context of one completion piece (stage 3): points on the scene's surfaces around the piece, in
its local frame, for the PointNet of the Path Refiner and the Motion Synthesizer.

The points are centres of near-surface SDF voxels (|SDF| ≤ one voxel) in a box of ±`half_m` along
the local x and y axes around the piece's centre, from `Z_BAND_M[0]` to `Z_BAND_M[1]` above the
floor. The floor itself is left out: it lies under every piece and would take most of the points.
Where no surface is in the box (open floor, or a mocap clip without a room) every point is
`EMPTY_POINT`, below the floor where no selected point can be; the network learns that as "nothing
near".
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch
from scipy.spatial import cKDTree

from scenemotion.completion.frames import LocalFrame, points_to_local
from scenemotion.geometry.preprocessed import PreprocessedScene

#: heights above the floor (metres) that scene points come from
Z_BAND_M: tuple[float, float] = (0.1, 2.0)
#: the local point every scene point is set to when the box holds no surface (1 m below the floor)
EMPTY_POINT: tuple[float, float, float] = (0.0, 0.0, -1.0)
#: SceneSurface objects kept per process (keyed by scene and preprocess digests)
_CACHE_SIZE = 16


def empty_points(n: int) -> np.ndarray:
    """(n, 3) float32: the documented fallback context (every point at EMPTY_POINT)."""
    return np.tile(np.asarray(EMPTY_POINT, np.float32), (n, 1))


class SceneSurface:
    """The near-surface voxel centres of one scene (world metres), indexed for box queries in xy."""

    def __init__(self, scene: PreprocessedScene, z_band_m: tuple[float, float] = Z_BAND_M) -> None:
        spec = scene.sdf.spec
        values = scene.sdf.values
        floor_z = float(scene.floor.floor_z)
        zs = spec.axis(2)
        k_ok = np.flatnonzero((zs >= floor_z + z_band_m[0]) & (zs <= floor_z + z_band_m[1]))
        if len(k_ok):
            sub = values[:, :, k_ok[0]:k_ok[-1] + 1]
            ijk = np.argwhere(np.abs(sub) <= spec.voxel_m)
            ijk[:, 2] += k_ok[0]
        else:
            ijk = np.zeros((0, 3), np.int64)
        self.xyz = (spec.origin[None] + spec.voxel_m * ijk).astype(np.float64)  # (K, 3)
        self.floor_z = floor_z
        self._tree = cKDTree(self.xyz[:, :2]) if len(self.xyz) else None

    def __len__(self) -> int:
        return len(self.xyz)

    def points(self, frame: LocalFrame, n: int, half_m: float, generator: torch.Generator,
               center_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """(n, 3) float32 local points in the box |x − cx|, |y − cy| ≤ half_m (local axes) around the local
        point `center_xy`, drawn with `generator` (without replacement when there are at least n, else
        with); `empty_points(n)` when the box holds none."""
        if self._tree is None:
            return empty_points(n)
        c_local = np.array([center_xy[0], center_xy[1], 0.0])
        # the box centre in the world, then every voxel within the box's circumscribed circle
        h = float(frame.heading)
        c, s = np.cos(h), np.sin(h)
        cw = np.asarray(frame.origin, np.float64)[:2] + np.array([c * c_local[0] - s * c_local[1],
                                                                  s * c_local[0] + c * c_local[1]])
        idx = np.asarray(self._tree.query_ball_point(cw, half_m * np.sqrt(2.0)), dtype=np.int64)
        if len(idx) == 0:
            return empty_points(n)
        loc = points_to_local(frame, self.xyz[idx])
        inside = (np.abs(loc[:, 0] - c_local[0]) <= half_m) & (np.abs(loc[:, 1] - c_local[1]) <= half_m)
        loc = loc[inside]
        if len(loc) == 0:
            return empty_points(n)
        if len(loc) >= n:
            pick = torch.randperm(len(loc), generator=generator)[:n].numpy()
        else:
            pick = torch.randint(0, len(loc), (n,), generator=generator).numpy()
        return loc[np.sort(pick)].astype(np.float32)


_SURFACES: "OrderedDict[tuple[str, str], SceneSurface]" = OrderedDict()


def scene_surface(scene: PreprocessedScene) -> SceneSurface:
    """The (cached) SceneSurface of a scene; the cache holds the last few scenes of the process."""
    key = (scene.scene_digest, scene.config.digest())
    surface = _SURFACES.get(key)
    if surface is None:
        surface = SceneSurface(scene)
        _SURFACES[key] = surface
        while len(_SURFACES) > _CACHE_SIZE:
            _SURFACES.popitem(last=False)
    else:
        _SURFACES.move_to_end(key)
    return surface


def scene_points(scene: PreprocessedScene, frame: LocalFrame, n: int, half_m: float, generator: torch.Generator,
                 center_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(n, 3) float32 local scene points of a piece (see the module docstring); `center_xy` is the box
    centre in the local frame (the piece's midpoint (L / 2, 0) for a piece of length L)."""
    return scene_surface(scene).points(frame, n, half_m, generator, center_xy)


def piece_center(end_local_xy: np.ndarray) -> tuple[float, float]:
    """Local box centre of a piece ending at `end_local_xy` (2,): the midpoint of its two ends."""
    e = np.asarray(end_local_xy, np.float64).reshape(2)
    return float(e[0] / 2), float(e[1] / 2)


__all__ = ["Z_BAND_M", "EMPTY_POINT", "empty_points", "SceneSurface", "scene_surface", "scene_points", "piece_center"]
