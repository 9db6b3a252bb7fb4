"""Scan-like shells of procedural rooms: determinism, one-sidedness, holes, noise, labels, ceiling, orientation.

One bedroom (seed 3) is built once and scanned with a lighter config than the default (fewer rays and
scanner positions, same face size, holes and noise), so that the module runs in well under a minute.
Coverage is measured on the original thick room: points sampled on a surface of the original count as
covered when the scan has a surface within `NEAR_M` of them.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import open3d as o3d
import pytest
import shapely
import trimesh
from shapely.ops import unary_union

from scenemotion.config import DEFAULT_ROOM, ScanConfig
from scenemotion.datasets.scan import ScanShell, make_scan_room, scan_room, scan_shell
from scenemotion.errors import ConfigError, SemanticsError
from scenemotion.geometry.scene import load_scene
from scenemotion.geometry.sdf import raycasting_scene
from scenemotion.io.layout import load_furniture

FAST = ScanConfig(viewpoints=16, rays_per_viewpoint=40_000)
SEED = 3
WALL_H = DEFAULT_ROOM.wall_height_m
#: a sampled point of the original is covered when the scan passes this close (noise σ is 5 mm)
NEAR_M = 0.025
FURNITURE = ("bed", "sofa", "chair", "table", "storage", "other")


@pytest.fixture(scope="module")
def scanned(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """The bedroom, its scan files, the same scan as arrays, and the variants the tests compare with."""
    out = tmp_path_factory.mktemp("scan")
    files = make_scan_room("bedroom", SEED, out, FAST)
    room = load_scene(files.original_mesh)
    layout = load_furniture(files.furniture)
    names = room.semantics.names
    args = (room.vertices, room.faces, room.semantics.face_labels, names)
    return SimpleNamespace(
        out=out, files=files, room=room, layout=layout, names=names, ids={n: i for i, n in names.items()},
        scan=load_scene(files.mesh), shell=scan_shell(*args, SEED, FAST, layout),
        other_seed=scan_shell(*args, SEED + 1, FAST, layout),
        no_holes=scan_shell(*args, SEED, FAST.replace(holes_per_m2=0.0), layout),
        open_top=scan_shell(*args, SEED, FAST.replace(ceiling=False), layout),
        reversed=scan_shell(room.vertices, room.faces[:, ::-1], room.semantics.face_labels, names, SEED, FAST,
                            layout),
    )


# --------------------------------------------------------------------------------------------------
# Helpers


def _normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (F, 3) and areas (F,)."""
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    length = np.linalg.norm(n, axis=1)
    return n / np.maximum(length, 1e-30)[:, None], length / 2


def _distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (N,) from points (N, 3) to the mesh."""
    scene = raycasting_scene(vertices, faces)
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()


def _sample(vertices: np.ndarray, faces: np.ndarray, mask: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """`count` area-uniform points (N, 3) on the masked faces, and the index (N,) of the face of each."""
    idx = np.flatnonzero(mask)
    sub = trimesh.Trimesh(vertices, faces[idx], process=False)
    points, face = trimesh.sample.sample_surface(sub, count, seed=0)
    return points, idx[face]


def _behind_furniture(scanned: SimpleNamespace, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N,) bool: wall points with a piece of furniture standing in front of them (hidden from the scanner)."""
    ahead = points + 0.3 * normals
    hidden = np.zeros(len(points), dtype=bool)
    for item in scanned.layout.items:
        fp = item.footprint_polygon().buffer(0.05)
        hidden |= shapely.contains_xy(fp, ahead[:, 0], ahead[:, 1]) & (points[:, 2] < item.size_m[2] + 0.05)
    return hidden


def _face_ids(a: ScanShell, b: ScanShell) -> tuple[np.ndarray, np.ndarray]:
    """Faces of two shells as int64 keys (F_a,), (F_b,) of their sorted corners' shared (pre-noise) positions."""
    _, ids = np.unique(np.vstack([a.clean_vertices, b.clean_vertices]), axis=0, return_inverse=True)
    ids = ids.reshape(-1)
    keys = []
    for faces, offset in ((a.faces, 0), (b.faces, len(a.clean_vertices))):
        c = np.sort(ids[faces + offset], axis=1).astype(np.int64)
        keys.append((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2])
    return keys[0], keys[1]


# --------------------------------------------------------------------------------------------------
# Files


def test_same_seed_gives_byte_identical_files_and_another_seed_other_holes_and_noise(
        scanned: SimpleNamespace, tmp_path: Path) -> None:
    again = scan_room(scanned.files.original_mesh, tmp_path, SEED, FAST)
    for a, b in ((scanned.files.mesh, again.mesh), (scanned.files.labels, again.labels),
                 (scanned.files.furniture, again.furniture)):
        assert a.name == b.name and a.read_bytes() == b.read_bytes(), a.name
    assert scanned.files.mesh.name == f"bedroom_{SEED}_scan.ply"
    assert again.stats == scanned.files.stats
    # the arrays are what the files hold
    shell: ScanShell = scanned.shell
    assert np.array_equal(scanned.scan.vertices, shell.vertices.astype(np.float32))
    assert np.array_equal(scanned.scan.faces, shell.faces)
    # another seed: other holes, other noise
    other: ScanShell = scanned.other_seed
    centres = {tuple(h["center"]) for h in shell.holes}
    assert shell.holes and not centres & {tuple(h["center"]) for h in other.holes}
    noise, other_noise = shell.vertices - shell.clean_vertices, other.vertices - other.clean_vertices
    assert noise.shape != other_noise.shape or not np.allclose(noise, other_noise)
    assert np.std(noise) == pytest.approx(np.std(other_noise), rel=0.05)


def test_labels_sidecar_has_one_label_per_face_in_the_input_vocabulary(scanned: SimpleNamespace) -> None:
    doc = json.loads(scanned.files.labels.read_text())
    original = json.loads(scanned.files.original_mesh.with_suffix(".labels.json").read_text())
    assert doc["format"] == original["format"] and doc["element"] == "face"
    assert doc["names"] == original["names"]
    scan = scanned.scan
    assert scan.semantics is not None and len(scan.semantics.face_labels) == len(scan.faces)
    assert scan.semantics.names == scanned.names
    present = {scanned.names[int(i)] for i in np.unique(scan.semantics.face_labels)}
    assert {"floor", "wall"} | {i.label for i in scanned.layout.items} == present
    assert scanned.files.furniture.read_bytes() == scanned.files.original_mesh.with_suffix(".furniture.json") \
        .read_bytes()
    assert scanned.files.stats["faces_kept"] == len(scan.faces)


def test_bad_seed_and_missing_sidecar_are_refused(scanned: SimpleNamespace, tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        scan_room(scanned.files.original_mesh, tmp_path, -1, FAST)
    with pytest.raises(ConfigError):
        scan_room(scanned.files.original_mesh, tmp_path, SEED, FAST.replace(max_edge_m=0.0))
    bare = tmp_path / "bare.ply"
    bare.write_bytes(scanned.files.original_mesh.read_bytes())
    with pytest.raises(SemanticsError):
        scan_room(bare, tmp_path, SEED, FAST)


# --------------------------------------------------------------------------------------------------
# Geometry


def test_walls_and_floor_are_single_sheets_facing_the_room(scanned: SimpleNamespace) -> None:
    room, scan, ids = scanned.room, scanned.scan, scanned.ids
    labels = room.semantics.face_labels
    normals, _ = _normals(room.vertices, room.faces)
    centroids = room.vertices[room.faces].mean(axis=1)
    rooms = unary_union([r.polygon() for r in scanned.layout.rooms])
    walls = labels == ids["wall"]
    lo, hi = room.vertices[np.unique(room.faces[walls])].min(0), room.vertices[np.unique(room.faces[walls])].max(0)
    probe = centroids + 0.05 * normals
    upright = walls & (np.abs(normals[:, 2]) < 0.1)
    room_side = upright & shapely.contains_xy(rooms, probe[:, 0], probe[:, 1])
    outer = upright & ((probe[:, :2] < lo[:2]) | (probe[:, :2] > hi[:2])).any(axis=1)

    # every wall, on its room side: covered where no furniture stands in front of it
    planes = {}
    for f in np.flatnonzero(room_side):
        axis = int(np.argmax(np.abs(normals[f])))
        planes.setdefault((axis, round(float(centroids[f, axis]), 3)), []).append(f)
    assert len(planes) == 4
    for key, faces in planes.items():
        mask = np.zeros(len(room.faces), dtype=bool)
        mask[faces] = True
        points, face = _sample(room.vertices, room.faces, mask, 4000)
        visible = ~_behind_furniture(scanned, points, normals[face])
        covered = _distance(scan.vertices, scan.faces, points[visible]) < NEAR_M
        assert covered.mean() >= 0.9, f"wall {key}: {covered.mean():.3f} of its room side scanned"
    # their outer faces are gone (but for the door jambs' edges)
    points, _ = _sample(room.vertices, room.faces, outer, 8000)
    assert (_distance(scan.vertices, scan.faces, points) < NEAR_M).mean() <= 0.03
    # the floor: its free top kept, nothing of the slab below it
    top = (labels == ids["floor"]) & (normals[:, 2] > 0.9) & (centroids[:, 2] > -1e-3)
    points, _ = _sample(room.vertices, room.faces, top, 8000)
    items = unary_union([i.footprint_polygon() for i in scanned.layout.items]).buffer(0.05)
    free = shapely.contains_xy(rooms, points[:, 0], points[:, 1]) & ~shapely.contains_xy(items, points[:, 0],
                                                                                           points[:, 1])
    assert (_distance(scan.vertices, scan.faces, points[free]) < NEAR_M).mean() >= 0.95
    assert scanned.files.stats["free_floor_seen_fraction"] >= 0.95
    assert scan.vertices[:, 2].min() > -0.05  # the slab's underside and sides (z = -0.1 .. 0) are gone
    # the kept floor faces up, the kept walls face into the room
    s_normals, s_areas = _normals(scan.vertices, scan.faces)
    s_labels = scan.semantics.face_labels
    floor_up = s_normals[s_labels == ids["floor"], 2]
    assert np.average(floor_up > 0.0, weights=s_areas[s_labels == ids["floor"]]) > 0.99  # noisy normals: sign only


def test_furniture_bottoms_and_backs_against_walls_are_gone(scanned: SimpleNamespace) -> None:
    room, shell, ids = scanned.room, scanned.shell, scanned.ids
    labels = room.semantics.face_labels
    normals, areas = _normals(room.vertices, room.faces)
    furniture = np.isin(labels, [ids[n] for n in FURNITURE if n in ids])
    top_z = room.vertices[room.faces][:, :, 2].max(axis=1)
    bottoms = furniture & (normals[:, 2] < -0.9) & (top_z < 0.05)
    assert areas[bottoms].sum() > 0.01  # the original has them
    # area of the scan's faces subdivided from each original face
    _, s_areas = _normals(shell.clean_vertices, shell.faces)
    kept = np.bincount(shell.parent, weights=s_areas, minlength=len(room.faces) + 2)[:len(room.faces)]
    assert kept[bottoms].sum() <= 0.02 * areas[bottoms].sum()
    s_normals, _ = _normals(shell.clean_vertices, shell.faces)
    low = shell.clean_vertices[shell.faces][:, :, 2].max(axis=1) < 0.05
    assert not (np.isin(shell.labels, [ids[n] for n in FURNITURE if n in ids]) & low & (s_normals[:, 2] < -0.9)).any()
    # backs: faces of an item standing against a wall that look at that wall from within a few cm of it
    (x0, y0), (x1, y1) = scanned.layout.rooms[0].min, scanned.layout.rooms[0].max
    centroids = room.vertices[room.faces].mean(axis=1)
    backs = np.zeros(len(room.faces), dtype=bool)
    for item in scanned.layout.items:
        behind = (-round(item.front[0]), -round(item.front[1]))
        axis, wall = {(0, 1): (1, y1), (0, -1): (1, y0), (1, 0): (0, x1), (-1, 0): (0, x0)}[behind]
        corners = np.asarray(item.footprint)[:, axis]
        if abs(wall - (corners.max() if max(behind) > 0 else corners.min())) > 0.1:
            continue  # not against a wall
        mine = furniture & shapely.contains_xy(item.footprint_polygon().buffer(0.005), centroids[:, 0],
                                               centroids[:, 1])
        backs |= mine & (normals[:, :2] @ np.array(behind, float) > 0.9) & (np.abs(centroids[:, axis] - wall) < 0.08)
    assert areas[backs].sum() > 0.05  # the bed's headboard, the wardrobe's and bedside table's backs
    assert kept[backs].sum() <= 0.05 * areas[backs].sum()


def test_holes_are_as_many_as_configured_and_never_wider_than_drawn(scanned: SimpleNamespace) -> None:
    shell, full, ids = scanned.shell, scanned.no_holes, scanned.ids
    hole_labels = [ids["wall"], ids["floor"]]
    _, full_areas = _normals(full.clean_vertices, full.faces)
    seen_area = full_areas[np.isin(full.labels, hole_labels)].sum()
    assert len(shell.holes) == round(FAST.holes_per_m2 * seen_area)
    assert shell.stats["holes"] == len(shell.holes) >= 5 and shell.stats["holes_with_opening"] >= 3
    centres = np.array([h["center"] for h in shell.holes])
    radii = np.array([h["diameter_m"] for h in shell.holes]) / 2
    assert (radii <= FAST.max_hole_diameter_m / 2).all()
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) - radii[:, None] - radii[None]
    assert (gaps[~np.eye(len(radii), dtype=bool)] >= -1e-6).all()  # disjoint: no two merge into one opening
    # the faces the holes removed: what the hole-free scan (same viewpoints and rays) has and this one lacks
    mine, full_keys = _face_ids(shell, full)
    removed = np.flatnonzero(~np.isin(full_keys, mine))
    assert len(removed) == sum(h["faces"] for h in shell.holes) > 0
    assert len(full.faces) - len(shell.faces) == len(removed)
    assert set(full.labels[removed]) <= set(hole_labels)
    corners = full.clean_vertices[full.faces[removed]]  # (R, 3, 3)
    inside = np.linalg.norm(corners[:, None] - centres[None, :, None], axis=3) <= radii[None, :, None] + 1e-9
    owner = inside.all(axis=2)
    assert owner.any(axis=1).all()  # each removed face lies entirely inside a hole
    for h, (hole, r) in enumerate(zip(shell.holes, radii)):
        pts = corners[owner[:, h]].reshape(-1, 3)
        if len(pts):
            span = np.linalg.norm(pts[:, None] - pts[None], axis=2).max()
            assert span <= 2 * r + 1e-9 and span == pytest.approx(hole["opening_m"], abs=1e-5)
    assert shell.stats["hole_max_opening_m"] <= FAST.max_hole_diameter_m


def test_vertex_noise_has_the_configured_spread_and_the_shell_stays_connected(scanned: SimpleNamespace) -> None:
    scan, room = scanned.scan, scanned.room
    labels = scan.semantics.face_labels
    # vertices of the walls and floor, against the original surface: |normal component| of the noise
    flat = np.unique(scan.faces[np.isin(labels, [scanned.ids["wall"], scanned.ids["floor"]])])
    flat = flat[scan.vertices[flat, 2] < WALL_H - 0.1]  # not the ceiling, which the original lacks
    dist = _distance(room.vertices, room.faces, scan.vertices[flat])
    sigma = np.median(dist) / 0.6745  # median of a half-normal is 0.6745 σ
    assert sigma == pytest.approx(FAST.noise_m, rel=0.3)
    assert dist.max() < 8 * FAST.noise_m
    # noise moved merged vertices: no coordinates repeat before the noise, so neighbours share vertices
    shell = scanned.shell
    assert len(np.unique(shell.clean_vertices, axis=0)) == len(shell.clean_vertices)
    assert np.std(shell.vertices - shell.clean_vertices) == pytest.approx(FAST.noise_m, rel=0.05)
    mesh = trimesh.Trimesh(shell.clean_vertices, shell.faces, process=False)
    assert len(mesh.face_adjacency) > 1.3 * len(shell.faces)  # a connected sheet, not a triangle soup


def test_every_face_looks_at_a_viewpoint_even_when_the_input_winding_is_reversed(scanned: SimpleNamespace) -> None:
    for shell in (scanned.shell, scanned.reversed):
        normals, _ = _normals(shell.clean_vertices, shell.faces)
        centroids = shell.clean_vertices[shell.faces].mean(axis=1)
        facing = np.einsum("fvk,fk->fv", shell.viewpoints[None] - centroids[:, None], normals)  # (F, K)
        assert (facing.max(axis=1) > -1e-4).all()
        floor = shell.labels == scanned.ids["floor"]
        assert (normals[floor, 2] > 0.9).mean() > 0.97
    assert scanned.shell.stats["flipped"] < 0.05 * len(scanned.shell.faces)
    ceiling_faces = scanned.reversed.parent >= len(scanned.room.faces)  # the ceiling is added facing down
    assert scanned.reversed.stats["flipped"] > 0.9 * (~ceiling_faces).sum()


def test_ceiling_is_there_facing_down_or_left_out(scanned: SimpleNamespace) -> None:
    area = sum(r.polygon().area for r in scanned.layout.rooms)
    for shell, wanted in ((scanned.shell, True), (scanned.open_top, False)):
        normals, areas = _normals(shell.clean_vertices, shell.faces)
        high = shell.clean_vertices[shell.faces][:, :, 2].min(axis=1) > WALL_H - 0.05
        down = high & (normals[:, 2] < -0.9)
        assert shell.stats["ceiling"] is wanted
        if wanted:
            assert areas[down].sum() >= 0.9 * area
            assert set(shell.labels[down]) == {scanned.ids["wall"]}
        else:
            assert not (high & (np.abs(normals[:, 2]) > 0.9)).any()
            assert shell.clean_vertices[:, 2].max() <= WALL_H + 1e-6


def test_without_a_layout_the_scanner_stands_on_free_floor(scanned: SimpleNamespace, tmp_path: Path) -> None:
    original = scanned.files.original_mesh
    for suffix in (".ply", ".labels.json"):
        (tmp_path / f"bare{suffix}").write_bytes(original.with_suffix("").with_suffix(suffix).read_bytes())
    light = FAST.replace(viewpoints=4, rays_per_viewpoint=10_000, max_edge_m=0.1)
    files = scan_room(tmp_path / "bare.ply", tmp_path / "out", SEED, light, name="mine")
    assert files.mesh.name == "mine_scan.ply" and files.furniture is None and files.original_mesh is None
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["mine_scan.labels.json", "mine_scan.ply"]
    assert load_scene(files.mesh).semantics is not None
    room = scanned.room
    shell = scan_shell(room.vertices, room.faces, room.semantics.face_labels, scanned.names, SEED, light)
    assert len(shell.viewpoints) == 4 * len(light.viewpoint_heights_m)
    clearance = _distance(room.vertices, room.faces, shell.viewpoints)
    assert clearance.min() >= 0.3 - 1e-3
    rect = scanned.layout.rooms[0]
    assert (shell.viewpoints[:, :2] > rect.min).all() and (shell.viewpoints[:, :2] < rect.max).all()
    assert sorted(set(np.round(shell.viewpoints[:, 2], 6))) == sorted(light.viewpoint_heights_m)


def test_dense_holes_stay_disjoint_so_that_no_opening_grows_past_its_diameter(scanned: SimpleNamespace) -> None:
    room, ids = scanned.room, scanned.ids
    dense = FAST.replace(viewpoints=4, rays_per_viewpoint=20_000, max_edge_m=0.1, holes_per_m2=6.0)
    shell = scan_shell(room.vertices, room.faces, room.semantics.face_labels, scanned.names, SEED, dense,
                       scanned.layout)
    _, areas = _normals(shell.clean_vertices, shell.faces)
    seen_area = areas[np.isin(shell.labels, [ids["wall"], ids["floor"]])].sum() + sum(h["area_m2"] for h in shell.holes)
    wanted = round(dense.holes_per_m2 * seen_area)
    assert 0.95 * wanted <= len(shell.holes) <= wanted  # a few may find no free spot
    centres = np.array([h["center"] for h in shell.holes])
    radii = np.array([h["diameter_m"] for h in shell.holes]) / 2
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) - radii[:, None] - radii[None]
    assert (gaps[~np.eye(len(radii), dtype=bool)] >= -1e-5).all()
    assert all(h["opening_m"] <= h["diameter_m"] + 1e-6 for h in shell.holes)
    assert sum(h["faces"] > 0 for h in shell.holes) > 50
