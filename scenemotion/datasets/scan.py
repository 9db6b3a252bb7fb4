"""Scan-like shells of procedural rooms: what a depth scanner standing inside the room would capture.

Real scene scans (Matterport3D, ScanNet, PROX) are not the closed, thick solids `make_room` builds:
they are one-sided sheets facing the room, with no outer wall faces, no wall tops, no floor
underside, no furniture bottoms or backs against walls, with holes where the sensor got no return,
and with noisy vertices. This module turns a room from `scenemotion.datasets.rooms` (or any mesh
with a `.labels.json` sidecar) into such a shell, drawn entirely from the seed, so that tests can
check that preprocessing and the stages after it cope with scans. World frame as in `rooms`: z up,
metres.

The shell, in order (`scan_shell`):

1. optionally a ceiling: a downward-facing plane at wall height over the walls' footprint,
   labelled "wall" (the vocabulary stays the input's);
2. every face subdivided to edges of at most `ScanConfig.max_edge_m`, labels following their faces;
3. visibility: `viewpoints` scanner positions on the free floor (room rectangles less furniture
   footprints, at least `VIEWPOINT_MARGIN_M` from walls and furniture), the scanner standing at each
   of `viewpoint_heights_m` at every position; from each of these viewpoints `rays_per_viewpoint`
   rays in random directions (a randomly rotated Fibonacci sphere: uniform and stratified, so that
   fewer faces are missed by chance); exactly the faces some ray hits first are kept;
4. holes in the "wall" and "floor" faces: `holes_per_m2` per m² of their kept area, diameters
   uniform in [0, `max_hole_diameter_m`], pairwise disjoint; a hole removes the faces whose three
   vertices all lie within its radius of its centre (a point on the surface), so that no opening is
   wider than its drawn diameter;
5. duplicate vertices merged (the shell stays connected), then Gaussian noise of σ = `noise_m` on
   every vertex;
6. every face oriented towards the side the scanner saw it from (faces hit more often from their
   back are flipped): normals face the room, as in real scan meshes.

Same mesh, sidecar and seed give byte-identical files.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import shapely
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation
from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box
from shapely.ops import unary_union

from scenemotion.config import DEFAULT_ROOM, DEFAULT_SCAN, RoomConfig, ScanConfig
from scenemotion.datasets.rooms import LABELS_FORMAT, make_room, ply_bytes
from scenemotion.errors import ConfigError, NoFloorError, SemanticsError
from scenemotion.geometry.scene import labels_path_for, load_scene
from scenemotion.geometry.sdf import raycasting_scene
from scenemotion.io.atomic import write_bytes_atomic
from scenemotion.io.layout import FurnitureLayout, load_furniture

#: scanner viewpoints keep at least this distance from every surface (walls, furniture, floor, at every
#: height) and stand at least this far outside every furniture footprint
VIEWPOINT_MARGIN_M = 0.3
#: the label the added ceiling gets (an existing one: the vocabulary stays the input's)
CEILING_LABEL = "wall"
#: the labels holes are punched in
HOLE_LABELS: tuple[str, ...] = ("wall", "floor")
#: candidate floor points drawn per viewpoint; the viewpoints are a farthest-point subset of them
_CANDIDATES_PER_VIEWPOINT = 64
#: redraws of a hole whose disc would overlap one already punched, before it is given up
_HOLE_TRIES = 50
#: an upward / downward face has |normal z| above this
_HORIZONTAL_COS = 0.9


# --------------------------------------------------------------------------------------------------
# Public data types


@dataclass(frozen=True)
class ScanFiles:
    """The files `scan_room` wrote (furniture: None when the room had no layout), the thick original
    room when `make_scan_room` built it, and the shell's statistics (see `ScanShell.stats`)."""

    mesh: Path
    labels: Path
    furniture: Path | None
    original_mesh: Path | None
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScanShell:
    """A scan-like shell in arrays, with what is needed to check it against the mesh it came from.

    `parent` indexes the input faces (F_in,), the ceiling's two triangles following them as F_in and
    F_in + 1. `flipped` marks faces whose winding was reversed because the scanner saw their back.
    `clean_vertices` are the merged vertices before the noise (same order as `vertices`).
    """

    vertices: np.ndarray  # (V, 3) float64, noisy
    faces: np.ndarray  # (F, 3) int64
    labels: np.ndarray  # (F,) int32, ids of the input vocabulary
    parent: np.ndarray  # (F,) int64
    flipped: np.ndarray  # (F,) bool
    clean_vertices: np.ndarray  # (V, 3) float64
    viewpoints: np.ndarray  # (K, 3) float64
    holes: tuple[dict[str, Any], ...]  #: centre, diameter_m (drawn), opening_m (widest removed span), faces, area_m2
    stats: dict[str, Any]


# --------------------------------------------------------------------------------------------------
# Entry points


def make_scan_room(
    kind: str,
    seed: int,
    out_dir: str | Path,
    config: ScanConfig = DEFAULT_SCAN,
    room_config: RoomConfig = DEFAULT_ROOM,
) -> ScanFiles:
    """`make_room(kind, seed)` into `out_dir`, then its scan shell as `<kind>_<seed>_scan.*` beside it."""
    room = make_room(kind, seed, out_dir, room_config)
    scanned = scan_room(room.mesh, out_dir, seed, config)
    return ScanFiles(scanned.mesh, scanned.labels, scanned.furniture, room.mesh, scanned.stats)


def scan_room(
    mesh_path: str | Path,
    out_dir: str | Path,
    seed: int,
    config: ScanConfig = DEFAULT_SCAN,
    name: str | None = None,
) -> ScanFiles:
    """Scan shell of a labelled room mesh; writes `<name or stem>_scan.{ply,labels.json,furniture.json}`.

    Reads `<stem>.labels.json` (required) and `<stem>.furniture.json` (optional: without it the
    scanner stands anywhere on the floor with `VIEWPOINT_MARGIN_M` of free space around it).
    """
    _check_seed(seed)
    mesh_path = Path(mesh_path)
    scene = load_scene(mesh_path)
    if scene.semantics is None:
        raise SemanticsError(labels_path_for(mesh_path), "is missing",
                             "scan a room with a labels sidecar (scenemotion make-room writes one)")
    furniture_path = mesh_path.with_name(mesh_path.stem + ".furniture.json")
    layout = load_furniture(furniture_path) if furniture_path.is_file() else None
    shell = scan_shell(scene.vertices, scene.faces, scene.semantics.face_labels, scene.semantics.names, seed,
                       config, layout, source=mesh_path)

    stem = f"{name or mesh_path.stem}_scan"
    out = Path(out_dir)
    mesh_out, labels_out = out / f"{stem}.ply", out / f"{stem}.labels.json"
    write_bytes_atomic(mesh_out, ply_bytes(shell.vertices, shell.faces,
                                           comment=f"scenemotion scan of {mesh_path.stem} seed {int(seed)}"))
    labels_doc = {"format": LABELS_FORMAT, "element": "face",
                  "names": {str(i): n for i, n in sorted(scene.semantics.names.items())},
                  "labels": shell.labels.tolist()}
    write_bytes_atomic(labels_out, (json.dumps(labels_doc, separators=(",", ":")) + "\n").encode())
    furniture_out = None
    if layout is not None:
        furniture_out = out / f"{stem}.furniture.json"
        write_bytes_atomic(furniture_out, furniture_path.read_bytes())
    return ScanFiles(mesh_out, labels_out, furniture_out, None, shell.stats)


def scan_shell(
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    seed: int,
    config: ScanConfig = DEFAULT_SCAN,
    layout: FurnitureLayout | None = None,
    source: str | Path = "<scene>",
) -> ScanShell:
    """The scan shell of a labelled mesh: vertices (V, 3), faces (F, 3), labels (F,) named by `names[id]`.

    `layout` (the room's furniture.json) places the scanner; `source` names the mesh in errors.
    """
    _check_seed(seed)
    _check_config(config)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (len(faces),):
        raise SemanticsError(source, f"has {labels.size} face labels for {len(faces)} faces", "pass one label a face")
    ids = {n: i for i, n in names.items()}
    rng_view, rng_rays, rng_holes, rng_noise = (np.random.default_rng(s)
                                                for s in np.random.SeedSequence(int(seed)).spawn(4))
    floor_z = layout.floor_z if layout is not None else _floor_top(vertices, faces, labels, ids)
    n_input = len(faces)

    # 1. ceiling
    if config.ceiling:
        if CEILING_LABEL not in ids:
            raise SemanticsError(source, f"has no {CEILING_LABEL!r} label for the ceiling",
                                 "scan with ScanConfig(ceiling=False)")
        vertices, faces, labels = _add_ceiling(vertices, faces, labels, ids[CEILING_LABEL])

    # 2. subdivision
    longest = float(np.linalg.norm(vertices[faces] - vertices[np.roll(faces, 1, axis=1)], axis=2).max())
    max_iter = max(1, math.ceil(math.log2(max(longest, config.max_edge_m) / config.max_edge_m))) + 8
    sub_v, sub_f, parent = trimesh.remesh.subdivide_to_size(vertices, faces, config.max_edge_m, max_iter=max_iter,
                                                            return_index=True)
    sub_f = np.asarray(sub_f, dtype=np.int64)
    parent = np.asarray(parent, dtype=np.int64)
    sub_labels = labels[parent]
    normals = np.cross(sub_v[sub_f[:, 1]] - sub_v[sub_f[:, 0]], sub_v[sub_f[:, 2]] - sub_v[sub_f[:, 0]])
    areas = 0.5 * np.linalg.norm(normals, axis=1)

    # 3. visibility
    bvh = raycasting_scene(sub_v, sub_f)
    viewpoints = _viewpoints(bvh, sub_v, sub_f, sub_labels, ids, layout, floor_z, rng_view, config)
    if not len(viewpoints):
        raise NoFloorError(source, f"has no free floor {VIEWPOINT_MARGIN_M} m from walls and furniture for the "
                           "scanner", "scan a room with free floor")
    front, back = _visibility(bvh, normals, viewpoints, rng_rays, config.rays_per_viewpoint)
    seen = (front + back) > 0

    # 4. holes
    hole_ids = [ids[n] for n in HOLE_LABELS if n in ids]
    holed, holes = _punch_holes(sub_v, sub_f, areas, seen & np.isin(sub_labels, hole_ids), rng_holes, config)
    keep = seen & ~holed

    # 5. merge, noise; 6. orientation
    out_f, clean, used_faces = _merge(sub_v, sub_f[keep])
    kept = np.flatnonzero(keep)[used_faces]
    flip = back[kept] > front[kept]
    out_f[flip] = out_f[flip][:, ::-1]
    noisy = clean + rng_noise.normal(0.0, config.noise_m, clean.shape)

    stats = _stats(n_input, sub_f, sub_v, areas, sub_labels, parent, ids, seen, keep, kept, flip, holes, layout,
                   floor_z, len(viewpoints), normals)
    return ScanShell(vertices=noisy, faces=out_f, labels=sub_labels[kept].astype(np.int32), parent=parent[kept],
                     flipped=flip, clean_vertices=clean, viewpoints=viewpoints, holes=tuple(holes), stats=stats)


def _check_seed(seed: int) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"scan seed {seed!r}: use a non-negative integer")


def _check_config(config: ScanConfig) -> None:
    """ScanConfig has no checks of its own; these are the ranges the shell needs."""
    if config.viewpoints < 1 or config.rays_per_viewpoint < 1:
        raise ConfigError("ScanConfig.viewpoints and rays_per_viewpoint must be >= 1")
    if not config.viewpoint_heights_m or min(config.viewpoint_heights_m) < VIEWPOINT_MARGIN_M:
        raise ConfigError(f"ScanConfig.viewpoint_heights_m={config.viewpoint_heights_m!r}: give heights of at least "
                          f"{VIEWPOINT_MARGIN_M} m (the scanner keeps that far from every surface, the floor too)")
    if not config.max_edge_m > 0:
        raise ConfigError(f"ScanConfig.max_edge_m={config.max_edge_m!r}: must be > 0")
    if config.holes_per_m2 < 0 or config.max_hole_diameter_m < 0 or config.noise_m < 0:
        raise ConfigError("ScanConfig.holes_per_m2, max_hole_diameter_m and noise_m must be >= 0")


# --------------------------------------------------------------------------------------------------
# Steps


def _floor_top(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, ids: dict[str, int]) -> float:
    """Without a layout: the highest upward "floor" face (the slab top), else the lowest vertex."""
    if "floor" in ids:
        mine = faces[labels == ids["floor"]]
        if len(mine):
            tri = vertices[mine]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            up = n[:, 2] > _HORIZONTAL_COS * np.linalg.norm(n, axis=1)
            if up.any():
                return float(tri[up][:, :, 2].max())
    return float(vertices[:, 2].min())


def _add_ceiling(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray,
                 label: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two downward-facing triangles at the walls' top over their (x, y) bounds (all vertices without walls)."""
    top = vertices[np.unique(faces[labels == label])] if (labels == label).any() else vertices
    (x0, y0, _), (x1, y1, z) = top.min(0), top.max(0)
    corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    base = len(vertices)
    ceiling = np.array([[0, 2, 1], [0, 3, 2]]) + base  # clockwise seen from above: normal −z
    return (np.vstack([vertices, corners]), np.vstack([faces, ceiling]),
            np.concatenate([labels, np.full(2, label, dtype=labels.dtype)]))


def _free_floor(layout: FurnitureLayout | None, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray,
                ids: dict[str, int]) -> Polygon:
    """Where the scanner may stand: room rectangles less furniture footprints, both kept at the margin."""
    m = VIEWPOINT_MARGIN_M
    if layout is not None and layout.rooms:
        rooms = unary_union([r.polygon() for r in layout.rooms]).buffer(-m, join_style="mitre")
        items = [it.footprint_polygon().buffer(m, join_style="mitre") for it in layout.items]
        return rooms.difference(unary_union(items)) if items else rooms
    mine = labels == ids["floor"] if "floor" in ids else np.ones(len(faces), bool)
    lo, hi = vertices[faces[mine]].reshape(-1, 3).min(0), vertices[faces[mine]].reshape(-1, 3).max(0)
    return shapely_box(lo[0] + m, lo[1] + m, hi[0] - m, hi[1] - m)


def _viewpoints(bvh: o3d.t.geometry.RaycastingScene, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray,
                ids: dict[str, int], layout: FurnitureLayout | None, floor_z: float, rng: np.random.Generator,
                config: ScanConfig) -> np.ndarray:
    """(K * H, 3) viewpoints: K positions, a farthest-point spread of seeded candidates on the free
    floor, each at the H heights (position-major).

    A candidate must have floor right below it and `VIEWPOINT_MARGIN_M` of free space around it at
    every scanner height.
    """
    region = _free_floor(layout, vertices, faces, labels, ids)
    heights = np.asarray(config.viewpoint_heights_m, dtype=np.float64)
    n_cand = config.viewpoints * _CANDIDATES_PER_VIEWPOINT
    cand = np.empty((0, 2))
    if not region.is_empty:
        x0, y0, x1, y1 = region.bounds
        for _ in range(20):  # rejection sampling in the bounds
            xy = rng.uniform((x0, y0), (x1, y1), size=(4 * n_cand, 2))
            cand = np.vstack([cand, xy[shapely.contains_xy(region, xy[:, 0], xy[:, 1])]])
            if len(cand) >= n_cand:
                break
        cand = cand[:n_cand]
    if len(cand):
        cand = cand[_free_around(bvh, labels, ids, cand, floor_z, heights)]
    if not len(cand):
        return np.empty((0, 3))
    xy = cand[_farthest_points(cand, config.viewpoints)]
    return np.column_stack([np.repeat(xy, len(heights), axis=0), floor_z + np.tile(heights, len(xy))])


def _free_around(bvh: o3d.t.geometry.RaycastingScene, labels: np.ndarray, ids: dict[str, int], xy: np.ndarray,
                 floor_z: float, heights: np.ndarray) -> np.ndarray:
    """(N,) bool: a "floor" face is the first hit straight down, and nothing lies within the margin."""
    ok = np.ones(len(xy), dtype=bool)
    for h in heights:
        pts = np.column_stack([xy, np.full(len(xy), floor_z + h)]).astype(np.float32)
        dist = bvh.compute_distance(o3d.core.Tensor(pts)).numpy()
        ok &= dist >= VIEWPOINT_MARGIN_M - 1e-3
    down = np.column_stack([xy, np.full(len(xy), floor_z + heights.min()), np.zeros((len(xy), 2)),
                            -np.ones(len(xy))]).astype(np.float32)
    hit = bvh.cast_rays(o3d.core.Tensor(down))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    valid = prim != o3d.t.geometry.RaycastingScene.INVALID_ID
    if "floor" in ids:
        valid[valid] = labels[prim[valid]] == ids["floor"]
    return ok & valid


def _farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of a greedy farthest-point subset of (N, 2) points, starting at the first; k at most N."""
    k = min(k, len(points))
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.asarray(chosen)


def _visibility(bvh: o3d.t.geometry.RaycastingScene, normals: np.ndarray, viewpoints: np.ndarray,
                rng: np.random.Generator, rays: int) -> tuple[np.ndarray, np.ndarray]:
    """First-hit counts per face (F,), (F,): rays that met its front side, and its back side."""
    sphere = _fibonacci_sphere(rays)
    hits = []  # 2 * face + (1 if the ray met its back)
    for origin in viewpoints:
        rot = Rotation.random(random_state=rng).as_matrix()
        d = sphere[:, :1] * rot[:, 0] + sphere[:, 1:2] * rot[:, 1] + sphere[:, 2:] * rot[:, 2]  # sphere @ rot.T
        cast = np.empty((rays, 6), dtype=np.float32)
        cast[:, :3], cast[:, 3:] = origin, d
        prim = bvh.cast_rays(o3d.core.Tensor(cast))["primitive_ids"].numpy().astype(np.int64)
        hit = prim != o3d.t.geometry.RaycastingScene.INVALID_ID
        prim, d = prim[hit], d[hit]
        hits.append(2 * prim + (np.einsum("ij,ij->i", d, normals[prim]) > 0))
    counts = np.bincount(np.concatenate(hits), minlength=2 * len(normals)).reshape(-1, 2)
    front, back = counts[:, 0], counts[:, 1]
    return front, back


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (equal-area rings, golden-angle turns)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _punch_holes(vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray, candidates: np.ndarray,
                 rng: np.random.Generator, config: ScanConfig) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """(F,) bool of the faces the holes remove, and one record per hole.

    Centres are area-uniform points on the `candidates` faces; a hole whose ball would overlap an
    earlier one is redrawn, so that two holes never merge into a wider opening.
    """
    removed = np.zeros(len(faces), dtype=bool)
    cand = np.flatnonzero(candidates)
    total = float(areas[cand].sum())
    count = round(config.holes_per_m2 * total)
    if count == 0 or not len(cand):
        return removed, []
    tri = vertices[faces[cand]]  # (C, 3, 3)
    tree = cKDTree(tri.mean(axis=1))
    cdf = np.cumsum(areas[cand]) / total
    longest = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())
    centres = np.empty((count, 3))
    radii = np.empty(count)
    holes: list[dict[str, Any]] = []
    for _ in range(count):
        for _ in range(_HOLE_TRIES):
            f = min(int(np.searchsorted(cdf, rng.uniform())), len(cand) - 1)
            a, b = rng.uniform(size=2)
            if a + b > 1.0:
                a, b = 1.0 - a, 1.0 - b
            c = tri[f, 0] + a * (tri[f, 1] - tri[f, 0]) + b * (tri[f, 2] - tri[f, 0])
            r = float(rng.uniform(0.0, config.max_hole_diameter_m)) / 2
            n = len(holes)
            if (np.linalg.norm(centres[:n] - c, axis=1) >= r + radii[:n]).all():
                break
        else:
            continue
        centres[len(holes)], radii[len(holes)] = c, r
        near = np.asarray(tree.query_ball_point(c, r + longest), dtype=np.int64)
        inside = near[(np.linalg.norm(tri[near] - c, axis=2) <= r).all(axis=1)] if len(near) else near
        removed[cand[inside]] = True
        corners = tri[inside].reshape(-1, 3)
        holes.append({"center": [round(float(v), 6) for v in c], "diameter_m": round(2 * r, 6),
                      "opening_m": round(float(pdist(corners).max()), 6) if len(corners) > 1 else 0.0,
                      "faces": len(inside), "area_m2": round(float(areas[cand[inside]].sum()), 6)})
    return removed, holes


def _merge(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices with equal coordinates and drop unused ones; faces left degenerate are dropped.

    Returns the new faces (F', 3), vertices (V', 3) sorted by coordinates, and the indices (F',) of
    the faces of `faces` that remain.
    """
    used, local = np.unique(faces, return_inverse=True)
    coords, inverse = np.unique(vertices[used] + 0.0, axis=0, return_inverse=True)
    merged = inverse.reshape(-1)[local.reshape(-1)].reshape(-1, 3).astype(np.int64)
    ok = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) & (merged[:, 0] != merged[:, 2])
    merged = merged[ok]
    still, compact = np.unique(merged, return_inverse=True)
    return compact.reshape(-1, 3).astype(np.int64), coords[still], np.flatnonzero(ok)


# --------------------------------------------------------------------------------------------------
# Statistics


def _stats(n_input: int, faces: np.ndarray, vertices: np.ndarray, areas: np.ndarray, labels: np.ndarray,
           parent: np.ndarray, ids: dict[str, int], seen: np.ndarray, keep: np.ndarray, kept: np.ndarray,
           flip: np.ndarray, holes: list[dict[str, Any]], layout: FurnitureLayout | None, floor_z: float,
           n_views: int, normals: np.ndarray) -> dict[str, Any]:
    """Face counts, kept fractions of the room-side floor, hole and orientation figures (JSON-ready)."""
    unit_z = normals[:, 2] / np.maximum(2 * areas, 1e-30)
    centroid = vertices[faces].mean(axis=1)
    floor = labels == ids.get("floor", -1)
    room_floor = floor & (unit_z > _HORIZONTAL_COS) & (np.abs(centroid[:, 2] - floor_z) < 1e-3)
    free_floor = room_floor.copy()
    room_wall = np.zeros(len(faces), dtype=bool)
    if layout is not None and layout.rooms:
        rooms = unary_union([r.polygon() for r in layout.rooms])
        room_floor &= shapely.contains_xy(rooms, centroid[:, 0], centroid[:, 1])
        items = unary_union([it.footprint_polygon() for it in layout.items])
        free_floor = room_floor & ~shapely.contains_xy(items, centroid[:, 0], centroid[:, 1])
        # wall faces whose front looks into a room rectangle (behind furniture included)
        probe = centroid + 0.05 * normals / np.maximum(2 * areas, 1e-30)[:, None]
        room_wall = ((labels == ids.get("wall", -1)) & (np.abs(unit_z) < 0.1)
                     & shapely.contains_xy(rooms, probe[:, 0], probe[:, 1]))

    def fraction(mask: np.ndarray, kept_mask: np.ndarray) -> float:
        total = float(areas[mask].sum())
        return round(float(areas[mask & kept_mask].sum()) / total, 4) if total > 0 else 0.0

    opening = [h for h in holes if h["faces"] > 0]
    return {
        "faces_input": int(n_input),
        "faces_subdivided": len(faces),
        "faces_seen": int(seen.sum()),
        "faces_kept": len(kept),
        "viewpoints": int(n_views),
        "area_subdivided_m2": round(float(areas.sum()), 3),
        "area_kept_m2": round(float(areas[kept].sum()), 3),
        "floor_seen_fraction": fraction(room_floor, seen),
        "free_floor_seen_fraction": fraction(free_floor, seen),
        "floor_kept_fraction": fraction(room_floor, keep),
        "room_wall_seen_fraction": fraction(room_wall, seen),
        "holes": len(holes),
        "holes_with_opening": len(opening),
        "hole_area_m2": round(sum(h["area_m2"] for h in holes), 4),
        "hole_max_diameter_m": max((h["diameter_m"] for h in holes), default=0.0),
        "hole_max_opening_m": max((h["opening_m"] for h in holes), default=0.0),
        "flipped": int(flip.sum()),
        "ceiling": bool(parent.max() >= n_input) if len(parent) else False,
    }
