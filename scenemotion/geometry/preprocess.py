"""Scene preprocessing, the cached first stage: mesh → SDF, floor/walkability maps, BPS features.

`preprocess_scene` is the one entry point. With a cache root it is content-addressed: the key is
the scene file's sha256 and the config digest, so a rerun on the same file is a cache hit and a
changed file or setting computes a new entry. Input errors are raised before anything is written.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from scenemotion.config import DEFAULT_PREPROCESS, PreprocessConfig
from scenemotion.errors import CacheCorruptError
from scenemotion.geometry.bps import BPSFeatures, basis_points, bps_encode
from scenemotion.geometry.cache import SceneCache
from scenemotion.geometry.floor import FloorMaps, floor_maps, floor_surfaces
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.room import room_sdf, room_space
from scenemotion.geometry.scene import Scene, load_scene, scene_digest
from scenemotion.geometry.sdf import GridSpec, SDFGrid, inside_on_grid, raycasting_scene, unsigned_distance_and_face

log = logging.getLogger(__name__)
StepCallback = Callable[[str], None]

#: preprocessing steps in order, as named in timings and progress callbacks
STEPS = ("load", "distance", "sign", "floor", "room", "bps", "write")


@contextmanager
def _timed(timings: dict[str, float], step: str, on_step: StepCallback | None) -> Iterator[None]:
    if on_step is not None:
        on_step(step)
    start = time.perf_counter()
    yield
    timings[step] = time.perf_counter() - start


def preprocess_scene(scene: str | Path | Scene, config: PreprocessConfig = DEFAULT_PREPROCESS,
                     cache_root: str | Path | None = None, on_step: StepCallback | None = None,
                     digest: str | None = None) -> PreprocessedScene:
    """Preprocess a scene (a path or a loaded `Scene`), reading and writing the cache when given one.

    `digest`: the scene's `scene_digest`, when the caller has computed it already (it keys the cache)."""
    cache = SceneCache(str(cache_root)) if cache_root is not None else None
    if digest is None:
        digest = scene.digest if isinstance(scene, Scene) else scene_digest(scene)
    if cache is not None:
        try:
            hit = cache.load(digest, config)
        except CacheCorruptError as exc:
            log.warning("%s; rebuilding it", exc)
            cache.remove(digest, config.digest())
            hit = None
        if hit is not None:
            return hit

    timings: dict[str, float] = {}
    with _timed(timings, "load", on_step):
        loaded = scene if isinstance(scene, Scene) else load_scene(scene, up=config.up)
    spec = GridSpec.around(loaded.bounds, config.voxel_m, config.pad_m)
    points = spec.points()
    with _timed(timings, "distance", on_step):
        rays = raycasting_scene(loaded.vertices, loaded.faces)  # one BVH for distances, floor rays, visibility
        dist, nearest_face = unsigned_distance_and_face(loaded.vertices, loaded.faces, points, rays)
    del points
    with _timed(timings, "sign", on_step):
        inside = inside_on_grid(loaded.vertices, loaded.faces, spec, dist)
    dist, inside, nearest_face = (a.reshape(spec.shape) for a in (dist, inside, nearest_face))
    with _timed(timings, "floor", on_step):
        surfaces = floor_surfaces(loaded.vertices, loaded.faces, spec, config, rays, loaded.path)
        winding = SDFGrid(spec=spec, values=np.where(inside, -dist, dist).astype(np.float32))
        first = floor_maps(surfaces, winding, config)
        if not first.walkable.any() and inside.any():
            # faces turned away from the room make the winding number call the room itself solid: the
            # room's free space alone then decides the sign
            log.warning("%s: the winding number puts the whole floor inside a solid (faces turned outward?); "
                        "ignoring it", loaded.path)
            inside = np.zeros_like(inside)
            winding = SDFGrid(spec=spec, values=dist.astype(np.float32))
            first = floor_maps(surfaces, winding, config)
    with _timed(timings, "room", on_step):
        space = room_space(dist, inside, spec, surfaces.top_z, first.walkable, surfaces.floor_z, rays,
                           config.seal_holes_m, config.step_m, config.body_height_m, config.floor_tolerance_m,
                           str(loaded.path))
        sdf = SDFGrid(spec=spec, values=room_sdf(dist, space.free, spec.voxel_m), nearest_face=nearest_face,
                      region=space.region)
        floor = floor_maps(surfaces, sdf, config)
    del dist, inside, winding
    with _timed(timings, "bps", on_step):
        bps = scene_bps(sdf, floor, config)
    labels, names = None, {}
    if loaded.semantics is not None:
        labels = loaded.semantics.face_labels[sdf.nearest_face].astype(np.int16)
        names = dict(loaded.semantics.names)
    result = PreprocessedScene(scene_digest=digest, config=config, sdf=sdf, floor=floor, bps=bps, labels=labels,
                               label_names=names, timings_s=timings)
    if cache is None:
        return result
    with _timed(timings, "write", on_step):
        uri = cache.store(result)
    return dataclasses.replace(result, timings_s=timings, cache_uri=uri)


def bps_cells(floor: FloorMaps, stride_m: float) -> np.ndarray:
    """Cells (N, 2) that get BPS features: every `stride_m` in x and y, where there is ground below.

    Ground includes the floor under furniture, so seats and beds get features too (the anchor stage
    places bodies there), not only walkable cells.
    """
    step = max(1, int(round(stride_m / floor.cell_m)))
    has_ground = np.isfinite(floor.ground_z)
    sub = np.zeros_like(has_ground)
    sub[step // 2::step, step // 2::step] = True
    return np.argwhere(has_ground & sub).astype(np.int32)


def scene_bps(sdf: SDFGrid, floor: FloorMaps, config: PreprocessConfig) -> BPSFeatures:
    """BPS features of the 2 x 2 x 2 m crops centred `bps_center_height_m` above the floor at `bps_cells`."""
    basis = basis_points(config.bps_points, config.bps_seed)
    cells = bps_cells(floor, config.bps_stride_m)
    xy = floor.center_of(cells)
    centers = np.column_stack([xy, np.full(len(cells), floor.floor_z + config.bps_center_height_m)])
    features = bps_encode(sdf, centers, basis, config.bps_radius_m)
    return BPSFeatures(basis=basis, radius_m=config.bps_radius_m, cells=cells,
                       centers=centers.astype(np.float32), features=features)
