"""The room's free space (`scenemotion.geometry.room`): on one-sided, holed, open-topped scan shells and on
thick closed rooms, the space of the room is free and everything else — behind walls, under the floor,
beyond a doorway into nothing, inside furniture — reads negative in the SDF every stage uses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from trimesh.remesh import subdivide_to_size

from scenemotion.config import DEFAULT_PREPROCESS
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.room import FREE, OUTSIDE, SOLID
from scenemotion.geometry.sdf import compute_sdf
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.metrics import outside_room_per_frame
from scenemotion.optimize.losses import GridSampleSDF

from conftest import SAMPLE_SCENES

W, D, H = 4.0, 3.0, 2.5


def _quad(p0, u, v) -> trimesh.Trimesh:
    p0, u, v = (np.asarray(a, float) for a in (p0, u, v))
    return trimesh.Trimesh(np.array([p0, p0 + u, p0 + u + v, p0 + v]), [[0, 1, 2], [0, 2, 3]], process=False)


def shell(path: Path, holes: int = 20, hole_radius: float = 0.1, door: bool = True, ceiling: bool = False,
          flipped: bool = False, floor_past_east: float = 0.0, east_hole: float = 0.0, seed: int = 0) -> Path:
    """A 4 × 3 m room as a scanner sees it: one-sided floor and walls facing the room (5 cm triangles), an
    east doorway into nothing, `holes` holes up to `hole_radius`, a bottomless box against the south wall,
    a closed 4 cm table top, 4 mm vertex noise; optionally a ceiling, flipped faces, floor reaching
    `floor_past_east` beyond the east wall and one hole of radius `east_hole` in that wall."""
    rng = np.random.default_rng(seed)
    parts = [_quad([0, 0, 0], [W, 0, 0], [0, D, 0]), _quad([0, 0, 0], [0, 0, H], [W, 0, 0]),
             _quad([0, D, 0], [W, 0, 0], [0, 0, H]), _quad([0, 0, 0], [0, D, 0], [0, 0, H]),
             _quad([W, 0, 0], [0, 0, H], [0, D, 0])]
    if ceiling:
        parts.append(_quad([0, 0, H], [0, D, 0], [W, 0, 0]))
    if floor_past_east:
        parts.append(_quad([W, 0, 0], [floor_past_east, 0, 0], [0, D, 0]))
    m = trimesh.util.concatenate(parts)
    v, f = subdivide_to_size(m.vertices, m.faces, 0.05)
    m = trimesh.Trimesh(v, f, process=True)
    c, tri = m.triangles_center, m.triangles
    keep = np.ones(len(m.faces), bool)
    if door:
        keep &= ~((np.abs(c[:, 0] - W) < 1e-6) & (c[:, 1] > 1.2) & (c[:, 1] < 2.1) & (c[:, 2] < 2.0))
    for _ in range(holes):
        centre = c[rng.integers(len(c))]
        keep &= ~(np.linalg.norm(tri - centre, axis=2) < rng.uniform(0.3, 1.0) * hole_radius).all(axis=1)
    if east_hole:
        keep &= ~(np.linalg.norm(tri - np.array([W, 0.6, 1.2]), axis=2) < east_hole).all(axis=1)
    m.update_faces(keep)
    m.remove_unreferenced_vertices()
    sofa = trimesh.creation.box(extents=[1.8, 0.8, 0.7]).apply_translation([1.5, 0.45, 0.45])
    sofa.update_faces(sofa.face_normals[:, 2] > -0.5)  # no bottom, 10 cm above the floor
    top = trimesh.creation.box(extents=[1.2, 0.8, 0.04]).apply_translation([2.8, 2.0, 0.73])
    out = trimesh.util.concatenate([m, sofa, top])
    if flipped:
        out.faces = out.faces[:, ::-1]
    out.vertices = out.vertices + rng.normal(0, 0.004, out.vertices.shape)
    out.export(path)
    return path


def _pre(path: Path):
    return preprocess_scene(path, DEFAULT_PREPROCESS)


def _grid_points(pre):
    spec = pre.sdf.spec
    return np.meshgrid(*[spec.axis(d) for d in range(3)], indexing="ij")


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    return _pre(shell(tmp_path_factory.mktemp("shell") / "shell.ply"))


def test_holes_up_to_20_cm_do_not_let_the_room_through_its_walls_or_floor(scan) -> None:
    x, y, z = _grid_points(scan)
    free = scan.sdf.region == FREE
    beyond = (x < -0.03) | (x > W + 0.03) | (y < -0.03) | (y > D + 0.03) | (z < -0.03)
    assert free.sum() > 0.5 * (W * D * 2.0) / 0.05 ** 3  # most of the room is free
    assert not (free & beyond).any()
    pts = np.array([[2.0, -0.3, 1.0], [-0.2, 1.5, 1.0], [2.0, 1.5, -0.15], [2.0, 1.5, 1.0]])
    sdf, region = scan.sdf.query(pts), scan.sdf.region_at(pts)
    assert (sdf[:3] < -0.1).all() and list(region[:3]) == [OUTSIDE] * 3
    assert sdf[3] > 0.3 and region[3] == FREE


def test_a_doorway_into_nothing_ends_the_room_at_its_threshold(scan) -> None:
    pts = np.array([[W - 0.3, 1.65, 1.0], [W + 0.1, 1.65, 1.0], [W + 0.2, 1.65, 0.5]])
    sdf, region = scan.sdf.query(pts), scan.sdf.region_at(pts)
    assert sdf[0] > 0.2 and region[0] == FREE
    assert (sdf[1:] < 0).all() and (region[1:] == OUTSIDE).all()
    assert not scan.floor.walkable[scan.floor.cell_of(np.array([W + 0.15, 1.65]))[0],
                                   scan.floor.cell_of(np.array([W + 0.15, 1.65]))[1]]


def test_furniture_without_a_bottom_is_solid_inside_and_a_closed_table_top_too(scan) -> None:
    pts = np.array([[1.5, 0.45, 0.5], [1.5, 0.45, 0.05], [2.8, 2.0, 0.73], [2.8, 2.0, 1.0], [2.8, 2.0, 0.4]])
    sdf, region = scan.sdf.query(pts), scan.sdf.region_at(pts)
    assert sdf[0] < -0.2 and region[0] == SOLID  # the sofa's hollow inside
    assert sdf[1] < 0  # the 10 cm slot under it: no probe gets in
    assert sdf[2] < 0 and (sdf[3:] > 0.1).all()  # in the table top; above and under it free


def test_an_arm_pushed_through_a_shell_wall_is_penetration_and_outside_the_room(scan, body) -> None:
    rest = body(*body.rest_inputs(1)).vertices[0].numpy().astype(np.float64)
    # turn the rest body (left side at +x) by 90° about z so that its left side faces the north wall (+y),
    # and move it so that the hanging left arm reaches 10 cm through the wall
    turned = np.stack([-rest[:, 1], rest[:, 0], rest[:, 2]], axis=1)
    verts = turned + np.array([2.0, D + 0.10 - turned[:, 1].max(), 0.0])
    behind = verts[:, 1] > D + 0.03
    assert behind.any() and behind.mean() < 0.1  # the arm, not the body
    sdf = scan.sdf.query(verts)
    assert (sdf[behind] < 0).all() and sdf[verts[:, 1] > D + 0.08].max() < -0.04
    assert outside_room_per_frame(scan.sdf.region_at(verts[None]))[0] == 1.0
    g = GridSampleSDF(TorchSDF(scan.sdf))(torch.as_tensor(verts[behind], dtype=torch.float32)).numpy()
    np.testing.assert_allclose(g, sdf[behind], atol=2e-4)  # what the optimiser reads agrees


def test_a_wider_opening_joins_only_what_has_a_scanned_floor_behind_it(tmp_path) -> None:
    open_air = _pre(shell(tmp_path / "a.ply", holes=0, door=False, east_hole=0.3))
    porch = _pre(shell(tmp_path / "b.ply", holes=0, door=False, east_hole=0.3, floor_past_east=1.0))
    behind = np.array([[W + 0.4, 0.6, 1.2]])
    assert open_air.sdf.query(behind)[0] < 0 and open_air.sdf.region_at(behind)[0] == OUTSIDE
    assert porch.sdf.query(behind)[0] > 0  # a 60 cm hole onto a scanned porch: that is free space


def test_a_missing_ceiling_keeps_the_room_inside_and_a_ceiling_seals_it_from_above(tmp_path) -> None:
    open_top = _pre(shell(tmp_path / "open.ply", holes=0))
    closed = _pre(shell(tmp_path / "closed.ply", holes=0, ceiling=True))
    pts = np.array([[2.0, 1.5, 1.5], [2.0, -0.3, 1.5], [2.0, 1.5, H + 0.15]])
    assert open_top.sdf.query(pts[:1])[0] > 0 and closed.sdf.query(pts[:1])[0] > 0
    assert open_top.sdf.region_at(pts[1:2])[0] == OUTSIDE == closed.sdf.region_at(pts[1:2])[0]
    assert open_top.sdf.query(pts[2:])[0] > 0  # above the open room: still air over its own floor
    assert closed.sdf.query(pts[2:])[0] < 0 and closed.sdf.region_at(pts[2:])[0] == OUTSIDE


def test_faces_turned_away_from_the_room_give_the_same_room(tmp_path, scan) -> None:
    flipped = _pre(shell(tmp_path / "flipped.ply", flipped=True))
    assert flipped.sdf.values.shape == scan.sdf.values.shape
    x, y, z = _grid_points(scan)
    far = np.abs(scan.sdf.values) > 0.05
    agree = (flipped.sdf.values > 0) == (scan.sdf.values > 0)
    assert agree[far].mean() > 0.99


def test_a_small_floor_hole_stays_walkable(tmp_path) -> None:
    pre = _pre(shell(tmp_path / "holed.ply", holes=0, door=False))
    spot = np.array([1.0, 2.2])
    ij = pre.floor.cell_of(spot)
    assert pre.floor.walkable[ij[0], ij[1]]
    one = trimesh.load(tmp_path / "holed.ply", process=False)
    tri = one.triangles
    hole = (np.linalg.norm(tri - np.array([*spot, 0.0]), axis=2) < 0.09).all(axis=1)
    one.update_faces(~hole)
    one.export(tmp_path / "holed2.ply")
    holed = _pre(tmp_path / "holed2.ply")
    assert hole.sum() > 5 and holed.floor.walkable[ij[0], ij[1]]
    assert holed.sdf.query(np.array([[*spot, 0.5]]))[0] > 0.4


def test_thick_closed_rooms_keep_the_free_space_inside_the_room() -> None:
    pre = preprocess_scene(SAMPLE_SCENES / "bedroom_0.ply", DEFAULT_PREPROCESS)
    from scenemotion.geometry.scene import load_scene

    sc = load_scene(SAMPLE_SCENES / "bedroom_0.ply")
    winding = compute_sdf(sc.vertices, sc.faces, pre.sdf.spec).values
    zs = pre.sdf.spec.axis(2)
    band = (zs > pre.floor.floor_z + 0.05) & (zs < pre.floor.floor_z + 2.0)
    in_room = (winding > 0.05) & np.isfinite(pre.floor.ground_z)[:, :, None] & band[None, None, :]
    assert (pre.sdf.values[in_room] > 0).mean() > 0.99
    # the same distances where it stays free, but near the entrance door (its threshold now ends the room)
    # and around hollow furniture (its inside is solid now)
    same = np.isclose(pre.sdf.values, winding, atol=1e-6)
    assert same[in_room & (pre.sdf.values > 0)].mean() > 0.97


def test_a_room_too_low_for_a_person_is_a_clear_error_and_caches_nothing(tmp_path) -> None:
    from scenemotion.errors import NoFloorError

    parts = [_quad([0, 0, 0], [3, 0, 0], [0, 3, 0]), _quad([0, 0, 0.6], [0, 3, 0], [3, 0, 0])]
    for p0, u in (([0, 0, 0], [3, 0, 0]), ([3, 0, 0], [0, 3, 0]), ([3, 3, 0], [-3, 0, 0]), ([0, 3, 0], [0, -3, 0])):
        parts.append(_quad(p0, [0, 0, 0.6], u))
    trimesh.util.concatenate(parts).export(tmp_path / "crawlspace.ply")
    with pytest.raises(NoFloorError, match="crawlspace.ply.*no free space above the walkable floor"):
        preprocess_scene(tmp_path / "crawlspace.ply", DEFAULT_PREPROCESS, cache_root=tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").rglob("manifest.json"))
