"""The evaluation metrics on hand-computed cases: cluster entropy, K-means, APD, Fréchet distance, path STD,
naturalness proxy, foot skating, and non-collision / contact of a real body in a real box room."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from scenemotion.body import load_body
from scenemotion.config import PreprocessConfig
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.metrics import (
    MetricInputError,
    anchor_diversity,
    anchor_features,
    apd,
    body_scene_scores,
    body_sdf_values,
    cluster_entropy,
    contact,
    contact_per_frame,
    fd,
    features_from_anchors,
    feet_from_vertices,
    foot_skating,
    frechet_distance,
    gaussian_fit,
    kmeans,
    length_ratio,
    max_frame_jump_m,
    mean_clearance,
    mean_distance_to_centre,
    naturalness,
    non_collision,
    path_diversity,
    placement_features,
    points_at_fractions,
    resample_by_arclength,
    sdf_clearance,
    turning_deg_per_m,
)

from conftest import shell, write

# ---- anchor diversity ------------------------------------------------------------------------------

@pytest.mark.parametrize("labels, expected", [
    ([0, 0, 1, 1], math.log(2)),
    ([3, 3, 3, 3], 0.0),
    ([5, 9, 2, 2], -(0.25 * math.log(0.25) * 2 + 0.5 * math.log(0.5))),  # sizes [1, 1, 2] = 1.5 ln 2
    (list(range(20)), math.log(20)),
])
def test_cluster_entropy_of_known_cluster_sizes(labels, expected):
    assert cluster_entropy(np.array(labels)) == pytest.approx(expected, abs=1e-12)


def test_entropy_of_sizes_one_one_two_is_one_and_a_half_ln_two():
    assert cluster_entropy(np.array([0, 1, 2, 2])) == pytest.approx(1.5 * math.log(2), abs=1e-12)


def test_kmeans_recovers_four_separated_blobs():
    rng = np.random.default_rng(3)
    centres = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 5.0]])
    truth = np.repeat(np.arange(4), [10, 20, 30, 40])
    x = centres[truth] + rng.normal(scale=0.1, size=(100, 3))
    c, labels = kmeans(x, k=4, seed=0)
    # the partition is the blobs' (up to renaming): each blob one label, four different labels
    mapping = {t: set(labels[truth == t].tolist()) for t in range(4)}
    assert all(len(s) == 1 for s in mapping.values())
    assert len(set.union(*mapping.values())) == 4
    for t in range(4):
        assert np.linalg.norm(c[labels[truth == t][0]] - centres[t]) < 0.1
    p = np.array([10, 20, 30, 40]) / 100
    assert cluster_entropy(labels) == pytest.approx(-(p * np.log(p)).sum())


def test_kmeans_is_deterministic_for_a_seed_and_caps_k_at_n():
    x = np.random.default_rng(0).normal(size=(60, 7))
    a, b = kmeans(x, 20, seed=5), kmeans(x, 20, seed=5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    five = np.arange(10.0).reshape(5, 2) ** 2
    c, labels = kmeans(five, k=20, seed=0)
    assert len(c) == 5 and sorted(labels.tolist()) == [0, 1, 2, 3, 4]
    d = anchor_diversity(five, k=20)
    assert d["entropy"] == pytest.approx(math.log(5)) and d["mean_distance"] == pytest.approx(0.0, abs=1e-12)


def test_mean_distance_to_centre_of_a_known_configuration():
    x = np.array([[0.0, 0.0], [2.0, 0.0], [5.0, 8.0]])
    centres = np.array([[1.0, 0.0], [5.0, 5.0]])
    assert mean_distance_to_centre(x, centres, np.array([0, 0, 1])) == pytest.approx((1 + 1 + 3) / 3)


def test_anchor_diversity_of_two_tight_pairs():
    x = np.array([[0.0, 0.0], [0.0, 0.2], [9.0, 0.0], [9.0, 0.6]])
    d = anchor_diversity(x, k=2, seed=1)
    assert d["entropy"] == pytest.approx(math.log(2))
    assert d["mean_distance"] == pytest.approx((0.1 * 2 + 0.3 * 2) / 4)


def test_anchor_features_put_yaw_on_the_unit_circle():
    pose = np.arange(12.0).reshape(2, 6)
    transl = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, 0.9]])
    yaw = np.array([math.pi, -math.pi / 2])
    f = anchor_features(pose, transl, yaw)
    assert f.shape == (2, 11)
    assert np.array_equal(f[:, :6], pose) and np.array_equal(f[:, 6:9], transl)
    assert np.allclose(f[:, 9:], [[-1.0, 0.0], [0.0, -1.0]])
    assert np.allclose(placement_features(transl, np.array([math.pi, math.pi])),
                       placement_features(transl, np.array([-math.pi, math.pi])))


def test_features_from_anchors_pool_samples_and_filter_by_action():
    rng = np.random.default_rng(0)
    k, n, d = 3, 4, 12
    anchors = SimpleNamespace(actions=("sit", "stand", "sit", "lie"), pose=rng.normal(size=(k, n, d)),
                              transl=rng.normal(size=(k, n, 3)), yaw=rng.normal(size=(k, n)))
    full, pos = features_from_anchors(anchors, "sit")
    assert full.shape == (k * 2, d + 5) and pos.shape == (k * 2, 5)
    assert np.array_equal(full[1, :d], anchors.pose[0, 2]) and np.array_equal(pos[2, :3], anchors.transl[1, 0])
    assert features_from_anchors(anchors)[0].shape == (k * n, d + 5)
    with pytest.raises(MetricInputError):
        features_from_anchors(anchors, "squat")


# ---- motion ----------------------------------------------------------------------------------------

def test_apd_of_three_points_on_a_line():
    samples = np.array([0.0, 1.0, 3.0]).reshape(3, 1, 1)
    assert apd(samples) == pytest.approx((1 + 3 + 2) / 3)


def test_apd_is_the_distance_of_whole_flattened_sequences():
    a = np.zeros((4, 2))
    b = np.ones((4, 2))  # 8 values each differing by 1: distance sqrt(8), no division by T or F
    assert apd(np.stack([a, b])) == pytest.approx(math.sqrt(8))
    with pytest.raises(MetricInputError):
        apd(a[None])


def test_frechet_distance_of_1d_gaussians_is_the_closed_form():
    m1, s1, m2, s2 = 1.0, 2.0, -0.5, 0.5  # standard deviations
    expected = (m1 - m2) ** 2 + (s1 - s2) ** 2
    got = frechet_distance(np.array([m1]), np.array([[s1 ** 2]]), np.array([m2]), np.array([[s2 ** 2]]))
    assert got == pytest.approx(expected)


def test_frechet_distance_of_diagonal_gaussians_is_the_closed_form():
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, 1.0, -1.0])
    v1, v2 = np.array([1.0, 4.0, 0.25]), np.array([9.0, 1.0, 0.25])
    expected = ((mu1 - mu2) ** 2).sum() + ((np.sqrt(v1) - np.sqrt(v2)) ** 2).sum()
    assert frechet_distance(mu1, np.diag(v1), mu2, np.diag(v2)) == pytest.approx(expected)


def test_frechet_distance_of_rotated_gaussians_with_commuting_covariances():
    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s], [s, c]])  # the same principal axes: the root of the product is R diag(√ab) Rᵀ
    a, b = np.array([4.0, 1.0]), np.array([1.0, 9.0])
    mu1, mu2 = np.array([1.0, 2.0]), np.array([-2.0, 6.0])
    expected = 9 + 16 + ((np.sqrt(a) - np.sqrt(b)) ** 2).sum()  # |Δμ|² = 3² + 4²; (2-1)² + (1-3)² = 5
    assert expected == pytest.approx(30.0)
    got = frechet_distance(mu1, rot @ np.diag(a) @ rot.T, mu2, rot @ np.diag(b) @ rot.T)
    assert got == pytest.approx(expected)


def test_frechet_distance_of_two_non_commuting_2d_gaussians():
    # tr √(Σ1 Σ2) of 2 × 2 matrices = √(tr(Σ1 Σ2) + 2 √(det Σ1 det Σ2)): Σ1 Σ2 = [[2, 4], [1, 8]], trace 10,
    # det Σ1 = 3, det Σ2 = 4, so FD = 4 + 5 − 2 √(10 + 2 √12) = 9 − 2 √16.9282 = 0.771220...
    s1, s2 = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([[1.0, 0.0], [0.0, 4.0]])
    expected = 4 + 5 - 2 * math.sqrt(10 + 2 * math.sqrt(12))
    assert expected == pytest.approx(0.771220, abs=1e-6)
    assert frechet_distance(np.zeros(2), s1, np.zeros(2), s2) == pytest.approx(expected)
    assert frechet_distance(np.zeros(2), s1, np.ones(2), s2) == pytest.approx(expected + 2)


def test_frechet_distance_of_identical_gaussians_is_zero_even_when_singular():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 5))
    sigma = a @ a.T
    assert frechet_distance(np.ones(5), sigma, np.ones(5), sigma) == pytest.approx(0.0, abs=1e-6)
    low_rank = a[:, :2] @ a[:, :2].T  # rank 2 of 5: sqrtm of the product is singular
    assert frechet_distance(np.zeros(5), low_rank, np.zeros(5), low_rank) == pytest.approx(0.0, abs=1e-3)


def test_fd_of_a_shifted_copy_is_the_squared_shift():
    x = np.random.default_rng(2).normal(size=(400, 4))
    shift = np.array([0.5, -1.0, 0.0, 2.0])
    assert fd(x + shift, x) == pytest.approx((shift ** 2).sum(), rel=1e-6)
    mu, sigma = gaussian_fit(x)
    assert np.allclose(mu, x.mean(0)) and np.allclose(sigma, np.cov(x.T))


def test_foot_sliding_at_a_known_speed_on_the_floor():
    fps, speed, t = 30.0, 0.5, 31
    time = np.arange(t) / fps
    floor_z = 0.2
    sliding = np.stack([speed * time, np.zeros(t), np.full(t, floor_z + 0.01)], 1)
    lifted = np.stack([2.0 * time, np.ones(t), np.full(t, floor_z + 0.3)], 1)  # in the air: not counted
    planted = np.stack([np.zeros(t), np.full(t, 2.0), np.full(t, floor_z)], 1)
    assert foot_skating(np.stack([sliding, lifted], 1), fps, floor_z) == pytest.approx(speed)
    assert foot_skating(np.stack([sliding, planted], 1), fps, floor_z) == pytest.approx(speed / 2)
    assert foot_skating(lifted[:, None], fps, floor_z) == 0.0


def test_a_real_body_gliding_on_the_floor_skates_at_its_speed():
    body = load_body("anny", "lowres")
    t, fps, speed = 12, 30.0, 0.8
    pose, orient, transl = body.rest_inputs(t)
    transl = transl + torch.stack([torch.arange(t) * speed / fps, torch.zeros(t), torch.zeros(t)], 1)
    with torch.no_grad():
        out = body(pose, orient, transl)
    feet = feet_from_vertices(out.vertices.numpy(), body.parts)
    assert feet.shape == (t, 2, 3) and np.all(np.abs(feet[:, :, 2]) < 0.01)
    assert foot_skating(feet, fps) == pytest.approx(speed, rel=1e-4)
    assert max_frame_jump_m(transl.numpy()) == pytest.approx(speed / fps, rel=1e-5)


def test_max_frame_jump_finds_the_one_jump():
    transl = np.zeros((6, 3))
    transl[3:] += [0.3, 0.4, 0.0]
    assert max_frame_jump_m(transl) == pytest.approx(0.5)


# ---- paths -----------------------------------------------------------------------------------------

def test_path_diversity_of_offset_copies_of_the_reference():
    ref = np.array([[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]])
    offsets = np.array([0.0, 1.0, 2.0, 5.0])
    paths = [ref + [0.0, c] for c in offsets]
    std = path_diversity(paths, ref)
    assert std.shape == (5,)
    assert np.allclose(std, offsets.std())  # every fraction: distance = the offset
    assert np.allclose(path_diversity([ref + [0.0, 3.0]] * 4, ref), 0.0)


def test_points_at_fractions_follow_arc_length():
    l_shape = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])  # length 3
    pts = points_at_fractions(l_shape, (0.0, 1 / 3, 0.5, 5 / 6, 1.0))
    assert np.allclose(pts, [[0, 0], [1, 0], [1.5, 0], [2, 0.5], [2, 1]])


def test_resampling_spaces_points_evenly_and_keeps_the_ends():
    l_shape = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    r = resample_by_arclength(l_shape, 0.5)
    assert np.allclose(r, [[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1]])
    assert len(resample_by_arclength(l_shape, 0.3)) == 8  # ceil(2 / 0.3) + 1, spacing 2 / 7 < 0.3


def test_naturalness_proxy_of_an_l_shaped_path():
    l_shape = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    straight = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert turning_deg_per_m(l_shape) == pytest.approx(90.0 / 2.0)  # one right angle in 2 m
    assert turning_deg_per_m(straight) == pytest.approx(0.0, abs=1e-9)
    assert length_ratio(l_shape, straight) == pytest.approx(math.sqrt(2))
    n = naturalness(l_shape, straight, clearance=lambda xy: xy[:, 1] + 0.1)
    assert n["clearance_m"] == pytest.approx(0.1 + 1 / 3) and n["length_m"] == pytest.approx(2.0)
    assert mean_clearance(straight, lambda xy: np.hypot(*xy.T)) == pytest.approx(math.sqrt(2) / 2)


# ---- physical plausibility ------------------------------------------------------------------------

def test_non_collision_and_contact_of_known_sdf_values():
    d = np.array([[0.1, -0.1, 0.3, 0.5],
                  [0.0, 0.2, 0.3, 0.4]])  # SDF = 0 is on the surface: not a collision
    assert non_collision(d) == pytest.approx((3 / 4 + 1) / 2)
    assert contact(d) == pytest.approx(0.5)  # any SDF < 0: frame 0 only
    assert contact(d, 0.02) == pytest.approx(0.5)  # |SDF| < 2 cm: frame 1 only
    assert contact(d, 0.02, count_inside=True) == pytest.approx(1.0)  # SDF < 2 cm: both


@pytest.fixture(scope="module")
def box_room(tmp_path_factory):
    d = tmp_path_factory.mktemp("metrics_room")
    mesh = write(shell(3.0, 3.0), d / "room.ply")
    return preprocess_scene(mesh, PreprocessConfig(bps_points=64), cache_root=d / "cache")


def test_body_standing_vs_sunk_into_the_floor(box_room):
    body = load_body("anny", "lowres")
    assert box_room.floor.floor_z == pytest.approx(0.0, abs=1e-6)
    rest = body.rest_vertices[:, 2]
    depth = 0.03
    while torch.any(torch.abs(rest - rest.min() - depth) < 1e-4):  # no vertex right at the floor once sunk
        depth += 1e-3
    # frames: standing 5 mm above the floor, sunk by `depth`, floating 0.5 m up (all in the room's middle)
    heights = torch.tensor([0.005, -depth, 0.5]) - rest.min()
    pose, orient, transl = body.rest_inputs(3)
    transl = transl + torch.stack([torch.full((3,), 1.5), torch.full((3,), 1.5), heights], 1)
    with torch.no_grad():
        z = body(pose, orient, transl).vertices[..., 2].numpy()
    below = (z < 0).mean(1)  # independent of the SDF: fraction of vertices under the floor plane
    assert below[0] == 0 and below[2] == 0 and 0.005 < below[1] < 0.5

    for sdf in (box_room.sdf, TorchSDF(box_room.sdf)):
        d = body_sdf_values(body, sdf, pose, orient, transl, batch=2)
        assert d.shape == (3, body.num_vertices)
        assert np.allclose(d.min(1)[:2], [0.005, -depth], atol=1e-4)
        scores = body_scene_scores(body, sdf, pose, orient, transl, batch=2)
        assert scores["non_collision"] == pytest.approx(1.0 - below.mean())
        assert scores["contact"] == pytest.approx(1 / 3)  # only the sunk frame has a vertex inside
        assert scores["contact_within_m"] == pytest.approx(2 / 3)  # standing and sunk touch; floating does not


def test_body_pushed_into_a_wall_at_a_known_depth(box_room):
    """The box room's wall is the closed box x in [-0.1, 0]: push the standing body into it by `depth` along -x."""
    body = load_body("anny", "lowres")
    rest = body.rest_vertices
    depth = 0.04
    shift = -rest[:, 0].min() - depth  # the body's back-most x ends `depth` inside the wall (x < 0)
    pose, orient, transl = body.rest_inputs(2)
    transl = transl + torch.tensor([[shift, 1.5, 0.01 - rest[:, 2].min()], [shift + 1.0, 1.5, 0.01 - rest[:, 2].min()]])
    with torch.no_grad():
        x = body(pose, orient, transl).vertices[..., 0].numpy()
    inside = (x < 0).mean(1)  # independent of the SDF: the share of vertices past the wall's face
    assert 0 < inside[0] < 0.2 and inside[1] == 0
    d = body_sdf_values(body, box_room.sdf, pose, orient, transl)
    assert d[0].min() == pytest.approx(-depth, abs=2e-3) and d[1].min() > 0
    assert non_collision(d) == pytest.approx(1 - inside.mean(), abs=2e-3)
    assert contact(d) == pytest.approx(0.5)  # only the pushed-in frame has a vertex inside
    assert contact(d, 0.02) == pytest.approx(1.0)  # the free frame stands 1 cm above the floor: within 2 cm
    assert contact_per_frame(d, 0.005)[1] == 0.0  # ... but not within 5 mm


def test_bad_inputs_raise_metric_errors():
    with pytest.raises(MetricInputError):
        kmeans(np.array([[0.0, np.nan]]))
    with pytest.raises(MetricInputError):
        path_diversity([], np.zeros((2, 2)))
    with pytest.raises(MetricInputError):
        contact(np.zeros((2, 3)), threshold=0.0)
    with pytest.raises(MetricInputError):
        frechet_distance(np.zeros(2), np.eye(3), np.zeros(2), np.eye(2))


def test_sdf_clearance_is_the_distance_to_the_nearest_wall(box_room):
    clear = sdf_clearance(box_room.sdf.query, box_room.floor.floor_z)
    got = clear(np.array([[1.5, 1.5], [0.2, 1.5], [1.5, 2.9]]))
    assert np.allclose(got, [0.5, 0.2, 0.1], atol=2e-3)  # the middle is capped by the floor 0.5 m below
