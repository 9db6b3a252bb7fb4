"""SDF values and signs: analytic shapes, a non-watertight sample room, numpy vs torch lookups."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import torch
import trimesh

from scenemotion.geometry import GridSpec, compute_sdf, load_scene
from scenemotion.geometry.sdf import raycasting_scene
from scenemotion.geometry.sdf_torch import TorchSDF

from conftest import analytic_box_sdf, box


@pytest.fixture(scope="module")
def box_sdf():
    center, size = np.array([0.3, -0.2, 0.5]), np.array([1.0, 0.6, 0.8])
    mesh = box(size, center)
    spec = GridSpec.around(np.stack([center - size / 2, center + size / 2]), 0.05, 0.3)
    return compute_sdf(mesh.vertices, mesh.faces, spec), center, size


def test_box_sdf_matches_analytic_distance_and_sign_at_every_sample(box_sdf):
    grid, center, size = box_sdf
    expected = analytic_box_sdf(grid.spec.points().astype(np.float64), center, size).reshape(grid.spec.shape)
    assert np.abs(grid.values - expected).max() < 1e-5
    inside = expected < -1e-4
    assert inside.sum() > 100 and (grid.values[inside] < 0).all()
    assert (grid.values[expected > 1e-4] > 0).all()


def test_sphere_sdf_is_radius_minus_norm_within_tessellation_error():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    spec = GridSpec.around(mesh.bounds, 0.1, 0.4)
    grid = compute_sdf(mesh.vertices, mesh.faces, spec)
    expected = (np.linalg.norm(spec.points(), axis=1) - 1.0).reshape(spec.shape)
    assert np.abs(grid.values - expected).max() < 0.01
    assert np.sign(grid.values[np.abs(expected) > 0.02]).tolist() == np.sign(expected[np.abs(expected) > 0.02]).tolist()


def test_trilinear_lookup_between_samples_is_close_to_analytic(box_sdf):
    grid, center, size = box_sdf
    rng = np.random.default_rng(0)
    lo = grid.spec.origin
    hi = lo + grid.spec.voxel_m * (np.array(grid.spec.shape) - 1)
    pts = rng.uniform(lo, hi, size=(2000, 3))
    got = grid.query(pts)
    expected = analytic_box_sdf(pts, center, size)
    # trilinear is exact where the SDF is linear; the error is bounded near edges and corners
    assert np.abs(got - expected).max() < 0.03
    assert np.median(np.abs(got - expected)) < 1e-3


def test_lookup_outside_the_grid_grows_with_distance(box_sdf):
    grid, center, _ = box_sdf
    far = center + np.array([[3.0, 0, 0], [5.0, 0, 0]])
    near, farther = grid.query(far)
    expected = analytic_box_sdf(far, center, [1.0, 0.6, 0.8])
    assert farther > near > 2.0
    assert np.allclose([near, farther], expected, atol=0.05)


def test_numpy_gradient_points_away_from_the_box_and_matches_finite_differences(box_sdf):
    grid, center, _ = box_sdf
    pts = center + np.array([[0.7, 0.0, 0.0], [0.0, -0.5, 0.05], [0.0, 0.0, 0.6]])
    _, grad = grid.query_with_gradient(pts)
    assert np.allclose(grad, [[1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-3)
    eps = 1e-4
    fd = np.stack([(grid.query(pts + eps * e) - grid.query(pts - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    assert np.allclose(grad, fd, atol=1e-3)


def test_torch_lookup_equals_numpy_and_its_autograd_gradient_equals_the_numpy_gradient(box_sdf):
    grid, center, _ = box_sdf
    rng = np.random.default_rng(1)
    pts = center + rng.uniform(-1.2, 1.2, size=(500, 3))  # some outside the grid
    values, grad = grid.query_with_gradient(pts)
    tsdf = TorchSDF(grid, dtype=torch.float64)
    p = torch.tensor(pts, requires_grad=True)
    out = tsdf(p)
    out.sum().backward()
    assert np.allclose(out.detach().numpy(), values, atol=1e-6)
    assert np.allclose(p.grad.numpy(), grad, atol=1e-5)


def test_compiled_lookup_equals_scipys_trilinear_inside_and_the_box_distance_rule_outside_the_grid(box_sdf):
    # an independent interpolant: scipy's order-1 map_coordinates on the clamped grid coordinates, plus the
    # distance to the grid box with the clamped value's sign; float32 points (body vertices) as float64 ones
    from scipy import ndimage

    grid, center, _ = box_sdf
    rng = np.random.default_rng(2)
    pts = center + rng.uniform(-1.5, 1.5, size=(4000, 3))
    pts[:8] = grid.spec.origin + grid.spec.voxel_m * (np.array(grid.spec.shape) - 1) * rng.integers(0, 2, (8, 3))
    top = grid.spec.origin + grid.spec.voxel_m * (np.array(grid.spec.shape) - 1)
    outside = ~((pts >= grid.spec.origin) & (pts <= top)).all(1)
    assert 100 < outside.sum() < len(pts) - 100
    u = (pts - grid.spec.origin) / grid.spec.voxel_m
    clamped = np.clip(u, 0.0, np.array(grid.spec.shape) - 1)
    inner = ndimage.map_coordinates(grid.values, clamped.T, order=1, output=np.float64, prefilter=False)
    away = np.linalg.norm((u - clamped) * grid.spec.voxel_m, axis=1)
    expected = inner + np.where(inner < 0, -1.0, 1.0) * away
    assert np.abs(grid.query(pts) - expected).max() < 1e-9
    values, _ = grid.query_with_gradient(pts)
    assert np.abs(values - expected).max() < 1e-9
    as32 = pts.astype(np.float32)
    assert np.abs(grid.query(as32) - grid.query(as32.astype(np.float64))).max() == 0.0
    assert grid.query(pts.reshape(40, 100, 3)).shape == (40, 100)
    assert grid.query_with_gradient(pts.reshape(40, 100, 3))[1].shape == (40, 100, 3)


def _furniture_probes(furniture_json):
    """Points inside seats/beds (10 cm below their top surface, at their centre) and in free air."""
    layout = json.loads(furniture_json.read_text())
    inside = [[*item["center"], item["surface_height_m"] - 0.1] for item in layout["items"]
              if item["label"] in ("bed", "sofa") and item["surface_height_m"]]
    return np.array(inside)


def test_sign_is_right_inside_furniture_and_in_free_air_of_a_non_watertight_sample_room(sample_room):
    scene = load_scene(sample_room)
    mesh = scene.to_trimesh()
    assert not mesh.is_watertight, "the sample room should be a non-watertight mesh for this test to mean anything"
    spec = GridSpec.around(scene.bounds, 0.05, 0.25)
    grid = compute_sdf(scene.vertices, scene.faces, spec)
    inside = _furniture_probes(sample_room.with_name(sample_room.stem + ".furniture.json"))
    assert len(inside) >= 1
    assert (grid.query(inside) < 0).all(), grid.query(inside)
    # free air: 2.2 m above the floor, away from the walls, everywhere over the room (no ceiling)
    lo, hi = scene.bounds
    xs = np.linspace(lo[0] + 0.5, hi[0] - 0.5, 12)
    ys = np.linspace(lo[1] + 0.5, hi[1] - 0.5, 12)
    air = np.array([[x, y, 2.45] for x in xs for y in ys])
    dist = raycasting_scene(scene.vertices, scene.faces).compute_distance(
        o3d.core.Tensor(air.astype(np.float32))).numpy()
    air = air[dist > 0.1]
    assert len(air) > 50
    assert (grid.query(air) > 0).all()


def test_region_at_reads_the_nearest_sample_and_outside_off_the_grid():
    from scenemotion.geometry.sdf import SDFGrid

    spec = GridSpec(origin=(1.0, -2.0, 0.5), voxel_m=0.1, shape=(4, 5, 3))
    region = np.arange(60, dtype=np.uint8).reshape(4, 5, 3) % 3
    values = np.where(region == 0, 0.1, -0.1).astype(np.float32)
    grid = SDFGrid(spec, values, region=region)
    ijk = np.array([[0, 0, 0], [3, 4, 2], [2, 1, 1], [1, 3, 2]])
    at_samples = np.asarray(spec.origin) + ijk * spec.voxel_m
    jitter = np.array([0.04, -0.04, 0.03])  # within half a voxel: the same nearest sample
    assert grid.region_at(at_samples + jitter).tolist() == region[tuple(ijk.T)].tolist()
    off = np.array([[0.9, -2.0, 0.5], [1.0, -1.45, 0.5], [1.0, -2.0, 0.76]])  # just past a face of the grid
    assert grid.region_at(off).tolist() == [2, 2, 2]
    without = SDFGrid(spec, values)  # no region array: free where the SDF is >= 0, else solid
    assert without.region_at(at_samples[None]).tolist() == [np.where(values[tuple(ijk.T)] >= 0, 0, 1).tolist()]
