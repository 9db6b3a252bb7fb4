"""Basis point sets: a fixed, seeded basis in the unit ball and exact distances on known geometry."""

from __future__ import annotations

import numpy as np
import trimesh

from scenemotion.geometry import GridSpec, basis_points, bps_encode, compute_sdf


def test_basis_is_uniform_in_the_unit_ball_and_fixed_by_its_seed():
    b = basis_points(4096, seed=0)
    r = np.linalg.norm(b, axis=1)
    assert b.shape == (4096, 3) and r.max() <= 1.0
    # uniform in volume: a fraction 1/8 lies within radius 1/2
    assert abs((r < 0.5).mean() - 0.125) < 0.02
    assert np.array_equal(b, basis_points(4096, seed=0))
    assert not np.array_equal(b, basis_points(4096, seed=1))


def test_features_are_normalised_distances_to_a_floor_plane():
    floor = trimesh.creation.box([6, 6, 0.1]).apply_translation([0, 0, -0.05])
    grid = compute_sdf(floor.vertices, floor.faces, GridSpec.around(np.array([[-2, -2, -0.1], [2, 2, 2.2]]), 0.05, 0.2))
    basis = basis_points(256, seed=3)
    centers = np.array([[0.0, 0.0, 1.0], [0.5, -0.5, 1.5]])
    radius = 1.0
    feats = bps_encode(grid, centers, basis, radius)
    world = centers[:, None, :] + radius * basis[None]
    expected = np.abs(world[..., 2]) / radius  # distance to the plane z = 0 (inside the slab: |z|, ~0)
    above = world[..., 2] > 0
    assert np.abs(feats[above] - expected[above]).max() < 1e-3
    assert feats.shape == (2, 256) and feats.dtype == np.float32
