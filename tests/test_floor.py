"""Floor detection and walkability on constructed rooms: tables block, door gaps pass or not."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from scenemotion.config import PreprocessConfig
from scenemotion.errors import NoFloorError
from scenemotion.geometry import GridSpec, compute_sdf, detect_floor_z, load_scene
from scenemotion.geometry.floor import compute_floor_maps

from conftest import divider_with_gap, shell, table, write

CONFIG = PreprocessConfig()


def maps_of(path, config=CONFIG):
    scene = load_scene(path)
    grid = compute_sdf(scene.vertices, scene.faces, GridSpec.around(scene.bounds, config.voxel_m, config.pad_m))
    return compute_floor_maps(scene.vertices, scene.faces, grid, config, path)


def walkable_at(maps, xy) -> bool:
    i, j = maps.cell_of(np.asarray(xy))
    return bool(maps.walkable[i, j])


def test_cells_under_a_table_are_blocked_and_open_floor_is_walkable(table_room):
    maps = maps_of(table_room)
    assert maps.floor_z == pytest.approx(0.0, abs=1e-6)
    for xy in [(2.0, 1.5), (1.5, 1.3), (2.5, 1.7)]:  # under the table top
        assert not walkable_at(maps, xy)
    for xy in [(0.6, 0.6), (3.4, 2.4), (2.0, 0.5)]:
        assert walkable_at(maps, xy)
    # the body radius keeps cells near walls blocked; the wall itself and outside are never walkable
    assert not walkable_at(maps, (0.1, 1.5))
    assert not walkable_at(maps, (-0.05, 1.5))
    assert not walkable_at(maps, (-0.2, 1.5))


def test_walkable_area_is_the_room_minus_body_margins_and_the_table(table_room):
    maps = maps_of(table_room)
    r = CONFIG.body_radius_m
    free_room = (4.0 - 2 * r) * (3.0 - 2 * r)
    table_with_margin = (1.2 + 2 * r) * (0.8 + 2 * r) - (4 - np.pi) * r * r  # rounded corners
    expected = free_room - table_with_margin
    # conservative by up to one cell along each boundary
    assert expected - 1.5 < maps.walkable_area_m2 <= expected + 0.05


def _halves_connected(maps, width, depth) -> bool:
    labels, _ = ndimage.label(maps.walkable)
    a = labels[tuple(maps.cell_of(np.array([width / 2, depth / 4])))]
    b = labels[tuple(maps.cell_of(np.array([width / 2, 3 * depth / 4])))]
    return a != 0 and a == b


def test_a_door_gap_of_0_8_m_is_passable_at_the_default_body_radius(tmp_path):
    path = write(shell(4.0, 4.0) + divider_with_gap(4.0, 4.0, gap=0.8), tmp_path / "door08.ply")
    maps = maps_of(path)
    assert walkable_at(maps, (2.0, 2.0))
    assert _halves_connected(maps, 4.0, 4.0)


def test_a_gap_of_0_3_m_is_not_passable(tmp_path):
    path = write(shell(4.0, 4.0) + divider_with_gap(4.0, 4.0, gap=0.3), tmp_path / "door03.ply")
    maps = maps_of(path)
    assert not walkable_at(maps, (2.0, 2.0))
    assert not _halves_connected(maps, 4.0, 4.0)


def test_floor_is_found_at_its_own_height_not_assumed_zero(tmp_path):
    parts = shell(4.0, 3.0, floor_z=1.3) + table((2.0, 1.5), floor_z=1.3)
    path = write(parts, tmp_path / "raised.ply")
    maps = maps_of(path)
    assert maps.floor_z == pytest.approx(1.3, abs=1e-6)
    assert walkable_at(maps, (0.6, 0.6)) and not walkable_at(maps, (2.0, 1.5))
    assert np.nanmax(maps.ground_z) == pytest.approx(1.3, abs=1e-5)


def test_surface_height_map_sees_the_table_top(table_room):
    maps = maps_of(table_room)
    i, j = maps.cell_of(np.array([2.0, 1.5]))
    assert maps.surface_z[i, j] == pytest.approx(0.75, abs=1e-4)
    i, j = maps.cell_of(np.array([0.6, 0.6]))
    assert maps.surface_z[i, j] == pytest.approx(0.0, abs=1e-4)


def test_a_scene_without_a_floor_raises_no_floor_error(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    with pytest.raises(NoFloorError, match="up axis"):
        detect_floor_z(sphere.vertices, sphere.faces, tmp_path / "ball.ply")


def test_small_clutter_below_the_floor_does_not_count_as_the_floor(tmp_path):
    # a 20 x 20 cm tile 30 cm below the floor (scan noise) must not be taken for the floor
    parts = shell(4.0, 3.0) + [trimesh.creation.box([0.2, 0.2, 0.01]).apply_translation([1, 1, -0.3])]
    path = write(parts, tmp_path / "noise.ply")
    scene = load_scene(path)
    assert detect_floor_z(scene.vertices, scene.faces) == pytest.approx(0.0, abs=1e-6)
