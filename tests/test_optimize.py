"""Motion optimisation: a spoiled walk (sunk, sliding, pushed into a table) comes out on the floor, planted
and out of the table, near its input, anchors kept, deterministically; the vertex-subset body forward."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scenemotion.body import pose_code
from scenemotion.config import MotionOptimConfig
from scenemotion.datasets.corpus.gait import GaitStyle, RigGeometry, walk
from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.optimize import (
    GridSampleSDF,
    GroundHeight,
    detect_stance,
    foot_skate_m,
    optimization_vertex_ids,
    optimize_motion,
    penetration_stats,
)
from scenemotion.optimize.losses import penetration_depth
from scenemotion.optimize.motion import penetration_tolerances

from conftest import box, shell, write

FPS = 30.0
SINK_M = 0.05
TABLE = dict(size=[1.2, 0.8, 0.75], center=[2.0, 1.5, 0.375])  # a solid desk: x 1.4..2.6, y 1.1..1.9


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: the optimiser's many small ops stall when two threads share busy cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 4 x 3 m box room with a desk (a solid box: a 4 cm table top is thinner than a 5 cm SDF voxel)."""
    tmp = tmp_path_factory.mktemp("optimize")
    mesh = write(shell(4.0, 3.0) + [box(TABLE["size"], TABLE["center"])], tmp / "desk_room.ply")
    return preprocess_scene(mesh, cache_root=tmp / "cache")


@pytest.fixture(scope="module")
def sdf(scene):
    return TorchSDF(scene.sdf)


@pytest.fixture(scope="module")
def clean_walk(body, scene):
    """The corpus' procedural walk (planted stance feet) along y = 0.75 past the desk, x 0.6 -> 3.4."""
    rig = RigGeometry.from_joints(body.joint_names, body.rest_joints.double().numpy())
    w = walk(np.array([[0.6, 0.75], [3.4, 0.75]]), scene.floor.floor_z, -np.pi / 2, body.bone_names, rig,
             np.random.default_rng(0), FPS, GaitStyle())
    return (pose_code.encode(torch.as_tensor(w.local, dtype=torch.float32)),
            pose_code.rotmat_to_6d(torch.as_tensor(w.root, dtype=torch.float32)),
            torch.as_tensor(w.transl, dtype=torch.float32))


@pytest.fixture(scope="module")
def spoiled(clean_walk):
    """The walk as a completion network might spoil it: sunk 5 cm into the floor (ramped in over 10 frames
    from the anchors at both ends), the pelvis swaying +-2 cm along x at 1.5 Hz (stance feet slide), and
    9 frames pushed up to 23 cm sideways into the desk. Returns (pose, orient, transl, sunk, pushed)."""
    pose, orient, transl = clean_walk
    t = len(transl)
    n = np.arange(t)
    ramp = np.clip(np.minimum(n, t - 1 - n) / 10.0, 0, 1)
    bad = transl.numpy().astype(np.float64).copy()
    bad[:, 2] -= SINK_M * ramp
    bad[:, 0] += 0.02 * np.sin(2 * np.pi * 1.5 * n / FPS) * ramp
    pushed = np.flatnonzero(np.abs(transl[:, 0].numpy() - 2.0) < 0.15)
    bad[pushed, 1] += 0.23 * np.sin(np.pi * (np.arange(len(pushed)) + 1) / (len(pushed) + 1))
    return pose, orient, torch.as_tensor(bad, dtype=torch.float32), ramp == 1, pushed


@pytest.fixture(scope="module")
def anchors(spoiled):
    return np.array([0, len(spoiled[2]) - 1])


@pytest.fixture(scope="module")
def optimised(body, scene, sdf, spoiled, anchors):
    pose, orient, transl = spoiled[:3]
    return optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors, MotionOptimConfig(), FPS)


def joints_of(body, pose, orient, transl):
    with torch.no_grad():
        return body(pose, orient, transl).joints


# ---- what the optimisation does ---------------------------------------------------------------

def test_spoiled_walk_is_really_spoiled(body, scene, sdf, clean_walk, spoiled):
    pose, orient, transl, _, pushed = spoiled
    clean = penetration_stats(body, sdf, *clean_walk)
    bad = penetration_stats(body, sdf, pose, orient, transl)
    assert clean.max_m < 0.03 and bad.mean_m > 0.04 and bad.max_m > 0.06
    desk = penetration_stats(body, sdf, pose[pushed], orient[pushed], transl[pushed])
    assert desk.max_m > SINK_M + 0.01  # deeper than the floor: some vertices are in the desk
    stance = detect_stance(body, scene.floor, pose, orient, transl, FPS)
    assert foot_skate_m(body, scene.floor, pose, orient, transl, FPS, stance=stance) > 0.08
    assert foot_skate_m(body, scene.floor, *clean_walk, FPS, stance=stance) < 0.02


def test_optimisation_lifts_the_body_out_of_the_floor_and_the_desk(body, scene, sdf, spoiled, optimised):
    pose, orient, transl, _, pushed = spoiled
    before = penetration_stats(body, sdf, pose, orient, transl, ground=scene.floor)
    after = penetration_stats(body, sdf, optimised.pose, optimised.global_orient, optimised.transl, ground=scene.floor)
    assert after.mean_m < 0.05 * before.mean_m and after.max_m < 0.008
    assert after.non_collision > before.non_collision
    desk = penetration_stats(body, sdf, optimised.pose[pushed], optimised.global_orient[pushed],
                             optimised.transl[pushed])
    assert desk.max_m < 0.008
    assert optimised.losses_after["penetration"] < 0.01 * optimised.losses_before["penetration"]
    assert optimised.losses_after["total"] < optimised.losses_before["total"]


def test_stance_feet_stop_sliding_and_land_on_the_floor(body, scene, spoiled, optimised):
    pose, orient, transl = spoiled[:3]
    stance = optimised.stance
    assert stance.shape == (len(transl), 2) and 0.3 < float(stance.float().mean()) < 0.9
    before = foot_skate_m(body, scene.floor, pose, orient, transl, FPS, stance=stance)
    after = foot_skate_m(body, scene.floor, optimised.pose, optimised.global_orient, optimised.transl, FPS,
                         stance=stance)
    assert after < 0.2 * before
    own = foot_skate_m(body, scene.floor, optimised.pose, optimised.global_orient, optimised.transl, FPS)
    assert own < 0.2 * before  # with stance detected on the optimised motion itself
    with torch.no_grad():
        v = body(optimised.pose, optimised.global_orient, optimised.transl).vertices
    lowest = torch.stack([v[:, body.parts[f], 2].amin(1) for f in ("left_foot", "right_foot")], 1)
    gap = (lowest - scene.floor.floor_z)[stance]
    assert float(gap.abs().median()) < 0.003 and float(gap.min()) > -0.006 and float(gap.max()) < 0.01


def test_trajectory_stays_near_the_input(spoiled, optimised):
    pose, orient, transl, sunk, _ = spoiled
    d = (optimised.transl - transl).numpy()
    assert np.abs(d[:, :2]).max() < 0.04  # sway and the push are resolved mostly by the legs and a small step
    assert np.abs(d[:, :2]).mean() < 0.015
    lift = d[sunk, 2]
    assert 0.6 * SINK_M < np.median(lift) < 1.4 * SINK_M  # the sunk body comes up by about the sink
    angle = pose_code.geodesic_angle(pose_code.sixd_to_rotmat(optimised.global_orient),
                                     pose_code.sixd_to_rotmat(orient))
    assert float(angle.max()) < np.radians(8)
    # 6D codes come back orthonormal
    r = pose_code.sixd_to_rotmat(optimised.pose.reshape(len(pose), -1, 6))
    assert torch.allclose(pose_code.rotmat_to_6d(r).reshape(len(pose), -1), optimised.pose, atol=1e-6)


def test_anchor_frames_stay_at_their_anchors(body, scene, sdf, spoiled, anchors, optimised):
    pose, orient, transl = spoiled[:3]
    j0 = joints_of(body, pose[anchors], orient[anchors], transl[anchors])
    j1 = joints_of(body, optimised.pose[anchors], optimised.global_orient[anchors], optimised.transl[anchors])
    assert float((j1 - j0).norm(dim=-1).max()) < 1e-4  # pinned
    # held by the soft anchor term alone, they stay within a few mm
    soft = optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors,
                           MotionOptimConfig(pin_anchors=False), FPS)
    j2 = joints_of(body, soft.pose[anchors], soft.global_orient[anchors], soft.transl[anchors])
    assert float((j2 - j0).norm(dim=-1).max()) < 0.003
    free = optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors,
                           MotionOptimConfig(pin_anchors=False, w_anchor=0.0, iterations=30), FPS)
    j3 = joints_of(body, free.pose[anchors], free.global_orient[anchors], free.transl[anchors])
    assert float((j3 - j0).norm(dim=-1).max()) > 0.01  # without the term they drift by centimetres


def test_same_input_gives_identical_output(body, scene, sdf, spoiled, anchors, optimised):
    again = optimize_motion(body, sdf, scene.floor, *spoiled[:3], anchors, MotionOptimConfig(), FPS)
    for a, b in ((again.pose, optimised.pose), (again.global_orient, optimised.global_orient),
                 (again.transl, optimised.transl)):
        assert torch.equal(a, b)
    assert again.losses_after == optimised.losses_after and again.iterations == MotionOptimConfig().iterations


def test_a_batch_is_optimised_as_its_sequences_one_at_a_time(body, scene, sdf, spoiled, clean_walk):
    config = MotionOptimConfig(iterations=15)
    pose, orient, transl = spoiled[:3]
    sub = slice(0, 60)
    seqs = [(pose[sub], orient[sub], transl[sub]), tuple(x[sub] for x in clean_walk)]
    anchors = [[0, 59], [0, 30]]
    batch = optimize_motion(body, sdf, scene.floor, *(torch.stack(xs) for xs in zip(*seqs)), anchors, config, FPS)
    assert batch.pose.shape == (2, 60, body.pose_dim) and batch.stance.shape == (2, 60, 2)
    for k, (seq, frames) in enumerate(zip(seqs, anchors)):
        alone = optimize_motion(body, sdf, scene.floor, *seq, frames, config, FPS)
        assert torch.allclose(batch.transl[k], alone.transl, atol=2e-4)
        assert torch.allclose(batch.pose[k], alone.pose, atol=2e-3)


def test_zero_iterations_return_the_input(body, scene, sdf, spoiled, anchors):
    pose, orient, transl = spoiled[:3]
    res = optimize_motion(body, sdf, scene.floor, pose.numpy(), orient.numpy(), transl.numpy(), anchors,
                          MotionOptimConfig(iterations=0), FPS)
    rotations = lambda code: pose_code.sixd_to_rotmat(code.reshape(len(code), -1, 6))  # noqa: E731
    assert torch.equal(res.transl, transl)
    assert torch.allclose(rotations(res.pose), rotations(pose), atol=1e-6)  # the codes are re-orthonormalised
    assert res.losses_after == pytest.approx(res.losses_before, rel=1e-3, abs=1e-9) and res.iterations == 0


# ---- losses, lookups and the subset forward ---------------------------------------------------

def test_floor_penetration_counts_in_full_below_a_thin_slab(scene, sdf):
    """The shell's floor slab is 10 cm thick: 8 cm down, the room's SDF and the loss both say 8 cm (a plain
    mesh distance would say 2 cm there, to the slab's underside)."""
    ground = GroundHeight.from_floor(scene.floor)
    p = torch.tensor([[1.0, 0.6, scene.floor.floor_z - 0.08], [1.0, 0.6, scene.floor.floor_z + 0.3]])
    d = sdf(p)
    assert -0.10 < float(d[0]) < -0.06
    depth = penetration_depth(d, p[:, 2] - ground(p[:, :2]))
    assert abs(float(depth[0]) - 0.08) < 0.01 and float(depth[1]) == 0.0
    # resting parts may sink by their tolerance before they count
    inside = torch.tensor([-0.015, -0.03])
    assert torch.allclose(penetration_depth(inside, torch.ones(2), 0.02), torch.tensor([0.0, 0.01]))


def test_only_seat_and_back_vertices_get_a_penetration_tolerance(body):
    ids = optimization_vertex_ids(body, 4)
    tol = penetration_tolerances(body, ids, 0.02)
    resting = set(body.parts["buttocks"].tolist()) | set(body.parts["back"].tolist())
    expected = torch.tensor([0.02 if int(v) in resting else 0.0 for v in ids])
    assert torch.equal(tol, expected) and 10 < int((tol > 0).sum()) < 60


def test_ground_height_reads_the_floor_maps(scene):
    ground = GroundHeight.from_floor(scene.floor)
    xy = torch.tensor([[2.0, 1.5], [0.5, 2.5], [50.0, -50.0]])  # under the desk, open floor, far off the map
    z = ground(xy)
    assert torch.allclose(z, torch.full((3,), scene.floor.floor_z), atol=0.03)
    assert float(z[2]) == pytest.approx(scene.floor.floor_z)
    assert float(GroundHeight.flat(0.4)(xy)[1]) == pytest.approx(0.4)


def test_grid_sample_sdf_matches_torch_sdf(sdf):
    g = torch.Generator().manual_seed(0)
    lo = sdf.origin - 0.5
    span = (sdf.shape - 1).float() * sdf.voxel_m + 1.0  # a margin off the grid on every side
    points = (lo + torch.rand(4000, 3, generator=g) * span).requires_grad_(True)
    fast = GridSampleSDF(sdf)
    a, b = sdf(points), fast(points)
    assert torch.allclose(a, b, atol=1e-5)
    ga, = torch.autograd.grad(a.sum(), points)
    gb, = torch.autograd.grad(b.sum(), points)
    assert torch.allclose(ga, gb, atol=1e-2) and float((ga - gb).abs().mean()) < 1e-4


def test_vertex_subset_forward_equals_the_full_forward(body):
    g = torch.Generator().manual_seed(3)
    n = len(body.bone_names)
    axis = torch.nn.functional.normalize(torch.randn(6, n, 3, generator=g), dim=-1)
    pose = pose_code.encode(pose_code.axis_angle_to_rotmat(axis * torch.rand(6, n, 1, generator=g)))
    orient = pose_code.rotmat_to_6d(pose_code.random_rotmat((6,), generator=g))
    transl = torch.randn(6, 3, generator=g)
    full = body(pose, orient, transl)
    ids = optimization_vertex_ids(body, 4)
    assert 250 < len(ids) < 400 and set(body.parts["soles"].tolist()) <= set(ids.tolist())
    sub = body(pose, orient, transl, vertex_ids=ids)
    assert sub.vertices.shape == (6, len(ids), 3)
    assert torch.allclose(sub.vertices, full.vertices[:, ids], atol=1e-5)
    assert torch.equal(sub.joints, full.joints)
    unsorted = torch.tensor([7, 3, 3, 1000])
    assert torch.allclose(body(pose, orient, transl, vertex_ids=unsorted).vertices, full.vertices[:, unsorted],
                          atol=1e-5)
    with pytest.raises(BodyInputError, match="vertex_ids"):
        body(pose, orient, transl, vertex_ids=torch.tensor([0, body.num_vertices]))
    with pytest.raises(BodyInputError, match="vertex_ids"):
        body(pose, orient, transl, vertex_ids=torch.tensor([0.5]))


def test_bad_inputs_say_what_is_wrong(body, scene, sdf, spoiled):
    pose, orient, transl = spoiled[:3]
    bad = transl.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(BodyInputError, match="transl holds NaN"):
        optimize_motion(body, sdf, scene.floor, pose, orient, bad, [0])
    with pytest.raises(BodyInputError, match="anchor_frames"):
        optimize_motion(body, sdf, scene.floor, pose, orient, transl, [len(transl)])
    with pytest.raises(BodyInputError, match="pose must be"):
        optimize_motion(body, sdf, scene.floor, pose[:, :12], orient, transl, [0])
    with pytest.raises(BodyInputError, match="share"):
        optimize_motion(body, sdf, scene.floor, pose, orient[:-1], transl, [0])
    with pytest.raises(ConfigError, match="fps"):
        optimize_motion(body, sdf, scene.floor, pose, orient, transl, [0], fps=0.0)
    with pytest.raises(ConfigError):
        MotionOptimConfig(penetration_vertex_stride=0)


def test_support_lowers_a_floating_body_onto_the_floor(body, scene, sdf, clean_walk):
    """A walk lifted 12 cm off the floor mid-sequence (feet too high for stance) floats; the support term puts
    some vertex back within a few cm of a surface in every frame, and without it the body stays up."""
    pose, orient, transl = clean_walk
    t = len(transl)
    n = np.arange(t)
    lift = 0.12 * np.clip(np.minimum(n, t - 1 - n) / 10.0, 0, 1)
    up = transl.numpy().astype(np.float64).copy()
    up[:, 2] += lift
    up = torch.as_tensor(up, dtype=torch.float32)
    anchors = np.array([0, t - 1])

    def nearest_gap(res) -> np.ndarray:
        with torch.no_grad():
            v = body(res.pose, res.global_orient, res.transl).vertices
        d = np.minimum(scene.sdf.query(v.reshape(-1, 3).numpy()).reshape(t, -1), v[..., 2].numpy() - scene.floor.floor_z)
        return np.clip(d, 0, None).min(1)

    with_support = optimize_motion(body, sdf, scene.floor, pose, orient, up, anchors, MotionOptimConfig(), FPS)
    without = optimize_motion(body, sdf, scene.floor, pose, orient, up, anchors, MotionOptimConfig(w_support=0.0), FPS)
    floating = lift > 0.11
    assert nearest_gap(without)[floating].min() > 0.05
    assert nearest_gap(with_support)[floating].max() < 0.04
    assert with_support.losses_after["support"] < 0.1 * with_support.losses_before["support"]


# ---- the optimiser's shortcuts: active vertices, settling ---------------------------------------

def test_the_active_vertices_see_every_penetration_the_whole_subset_sees(body, scene, sdf, spoiled, anchors):
    from scenemotion.optimize.motion import MotionObjective, anchor_mask

    pose, orient, transl = (x[None] for x in spoiled[:3])
    mask = anchor_mask(anchors, 1, pose.shape[1])
    objective = MotionObjective(body, sdf, scene.floor, pose, orient, transl, mask, MotionOptimConfig(), FPS)
    with torch.no_grad():
        full = objective.terms(pose, orient, transl, full=True)
        active = objective.terms(pose, orient, transl, refresh=True)
        assert objective.active.shape == (1, pose.shape[1], MotionOptimConfig().scene_vertices_per_frame)
        # the sunk walk has every sole and more below the floor: all of them are among the 96 per frame
        assert float(active["penetration"]) == pytest.approx(float(full["penetration"]), rel=1e-5)
        assert float(active["support"]) == pytest.approx(float(full["support"]), abs=1e-9)
        few = MotionObjective(body, sdf, scene.floor, pose, orient, transl, mask,
                              MotionOptimConfig(scene_vertices_per_frame=4), FPS)
        assert float(few.terms(pose, orient, transl, refresh=True)["penetration"]) < 0.5 * float(full["penetration"])


def test_settling_brings_a_floating_body_down_without_entering_the_scene(body, scene, sdf, clean_walk):
    from scenemotion.optimize.motion import settle_onto_support

    pose, orient, transl = (x.numpy() for x in clean_walk)
    lifted = transl.copy()
    lifted[:, 2] += 0.12  # every frame floats 12 cm over the floor
    lookup = GridSampleSDF(sdf)
    margin = 0.01
    out = settle_onto_support(body, lookup, scene.floor, pose, orient, lifted, [0], margin)

    def gaps(tr):
        with torch.no_grad():
            v = body(torch.as_tensor(pose), torch.as_tensor(orient), torch.as_tensor(tr)).vertices
        return torch.minimum(lookup(v), v[..., 2] - scene.floor.floor_z).amin(1).numpy()

    after = gaps(out)
    assert np.abs(out[:, :2] - lifted[:, :2]).max() == 0 and out[0, 2] == lifted[0, 2]  # only down, anchor kept
    assert after.min() > -1e-4  # no vertex into the floor or the desk
    assert np.median(after[10:]) < margin + 0.005 and after[10:].max() < 0.03  # no floating frame left
    supported = settle_onto_support(body, lookup, scene.floor, pose, orient, transl, [0], margin)
    assert np.abs(supported - transl).max() < 0.005  # a walk on the floor stays (its swing frames barely move)


def _vertex_moves(body, pose, orient, transl) -> torch.Tensor:
    with torch.no_grad():
        v = body(torch.as_tensor(pose), torch.as_tensor(orient), torch.as_tensor(transl)).vertices
    return (v[1:] - v[:-1]).norm(dim=-1)  # (T - 1, V)


def test_the_optimiser_frees_a_limb_from_furniture_without_throwing_it_in_one_frame(body, scene, sdf, clean_walk):
    """Three frames of the walk jump 25 cm sideways into the desk (the input jumps there itself). Pulling them
    out may not move any vertex faster than the input did or 8 cm per frame (the jump term): without the term
    the optimiser adds 1-2 cm per frame (1.3-2.1 cm: Adam's path differs with the round-off of each code)."""
    pose, orient, transl = clean_walk
    bad = transl.numpy().astype(np.float64).copy()
    into = np.flatnonzero(np.abs(transl[:, 0].numpy() - 2.0) < 0.06)
    assert len(into) >= 2
    bad[into, 1] += 0.25
    bad = torch.as_tensor(bad, dtype=torch.float32)
    allowed = _vertex_moves(body, pose, orient, bad).clamp_min(MotionOptimConfig().max_vertex_move_m)
    excess = {}
    default = MotionOptimConfig()
    # with and without the jump term on every frame, and with it on the frames that need work (the default)
    for key, config in (("off", MotionOptimConfig(w_jump=0.0, window_margin_frames=0)),
                        ("on", MotionOptimConfig(window_margin_frames=0)), ("windows", default)):
        out = optimize_motion(body, sdf, scene.floor, pose, orient, bad, [0, len(bad) - 1], config, FPS)
        excess[key] = float((_vertex_moves(body, out.pose, out.global_orient, out.transl) - allowed).max())
        after = penetration_stats(body, sdf, out.pose, out.global_orient, out.transl, ground=scene.floor)
        assert after.max_m < 0.015  # out of the desk either way
    assert excess["on"] < 0.005 and excess["windows"] < 0.005
    assert excess["off"] > 0.01


def test_the_residual_tapers_to_zero_at_the_anchor_frames() -> None:
    from scenemotion.optimize.motion import anchor_taper

    mask = torch.zeros(2, 30, dtype=torch.bool)
    mask[0, [0, 20]] = True
    taper = anchor_taper(mask, 6)
    assert taper[0, 0] == 0 and taper[0, 20] == 0
    np.testing.assert_allclose(taper[0, 14:27].numpy(), np.r_[6, 5, 4, 3, 2, 1, 0, 1, 2, 3, 4, 5, 6] / 6)
    assert torch.all(taper[1] == 1)  # a sequence without anchors is free everywhere
    assert torch.equal(anchor_taper(mask, 0), (~mask).double())


def test_the_second_planting_may_not_undo_what_the_optimiser_freed(body, clean_walk):
    """`small_correction` keeps an after-motion where it moves no vertex more than the cap from the before-motion,
    and fades it out where it would move one further."""
    from scenemotion.optimize.motion import small_correction

    pose, orient, transl = (x.numpy() for x in clean_walk)
    after_t = transl.copy()
    after_t[:, 2] += 0.005  # 5 mm everywhere: kept
    after_t[40:50, 1] += 0.3  # 30 cm at ten frames: faded out there
    p, t = small_correction(body, (pose, orient, transl), (pose, orient, after_t), 0.02)
    np.testing.assert_allclose(t[:30], after_t[:30], atol=1e-6)
    assert np.abs(t[40:50, 1] - transl[40:50, 1]).max() < 0.04  # of 0.3
    np.testing.assert_allclose(p, pose, atol=2e-4)  # the same pose, re-orthonormalised


def test_held_pose_features_stay_as_the_input_has_them(body, scene, sdf, spoiled, anchors) -> None:
    """The features a completion network's training motions never vary (here: those the procedural walk
    never varies) are left alone by the Adam steps: the bones held whole, and the knees, which stay hinges
    (their off-hinge components held); every other feature still moves. A mask of the wrong size is refused
    with its expected size."""
    pose, orient, transl = spoiled[:3]
    held = pose.std(0) < 1e-7  # the walk's rest bones and a knee's off-hinge components
    per_bone = held.reshape(-1, 6)
    knees = [body.bone_names.index(f"lowerleg01.{s}") for s in "LR"]
    assert per_bone[knees].tolist() == [[True] * 4 + [False] * 2] * 2
    exact = per_bone.all(1)
    exact[knees] = True
    exact = exact[:, None].expand(-1, 6).reshape(-1) & held
    config = MotionOptimConfig(iterations=15)
    free = optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors, config, FPS)
    kept = optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors, config, FPS, held_pose=held)
    moved = lambda res: (res.pose - pose).abs().amax(0)  # noqa: E731
    assert float(moved(free)[exact].max()) > 1e-3  # without the mask the steps move them
    assert float(moved(kept)[exact].max()) < 1e-6
    assert float(moved(kept)[~held].max()) > 1e-3
    with pytest.raises(BodyInputError, match=f"\\({pose.shape[1]},\\) bool mask"):
        optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors, config, FPS, held_pose=held[:-1])


# ---- the frames the steps work on (optimize.windows) ------------------------------------------

def test_windows_keep_the_frames_near_work_and_pin_their_joins() -> None:
    from scenemotion.optimize.windows import FrameWindows

    need = np.zeros(100, bool)
    need[[30, 31, 70]] = True
    w = FrameWindows.around(need, margin=5)
    assert w.index.tolist() == list(range(25, 37)) + list(range(65, 76))
    assert w.segments == ((0, 12), (12, 23))
    assert torch.nonzero(~w.contiguous).flatten().tolist() == [11]  # kept frames 36 and 65 do not follow each other
    assert torch.nonzero(w.pins).flatten().tolist() == [0, 11, 12, 22]  # every join with a left-out frame
    # a gap shorter than min_gap is kept; the motion's own ends are no joins
    near = np.zeros(40, bool)
    near[[2, 20]] = True
    joined = FrameWindows.around(near, margin=3, min_gap=12)
    assert joined.index.tolist() == list(range(0, 24)) and joined.segments == ((0, 24),)
    assert torch.nonzero(joined.pins).flatten().tolist() == [23]
    assert FrameWindows.around(np.ones(10, bool), margin=2).complete
    assert len(FrameWindows.around(np.zeros(10, bool), margin=2).index) == 0


def test_segments_are_smoothed_each_on_its_own() -> None:
    from scenemotion.optimize.motion import smooth_in_time, temporal_kernel

    x = torch.randn(2, 30, 4, generator=torch.Generator().manual_seed(0))
    kernel = temporal_kernel(2.0)
    both = smooth_in_time(x, kernel, [(0, 12), (12, 30)])
    assert torch.allclose(both[:, :12], smooth_in_time(x[:, :12], kernel))
    assert torch.allclose(both[:, 12:], smooth_in_time(x[:, 12:], kernel))
    assert torch.equal(smooth_in_time(x, kernel, [(0, 30)]), smooth_in_time(x, kernel))


def test_terms_do_not_read_across_a_join() -> None:
    """Two stretches laid end to end with a 1 m step between them: smoothness and skate see no step there."""
    from scenemotion.optimize import losses

    t = torch.linspace(0, 1, 20)
    path = torch.stack([t, torch.zeros(20), torch.zeros(20)], -1)
    path[10:, 0] += 1.0  # the join
    joined = torch.ones(19, dtype=torch.bool)
    joined[9] = False
    joints = path[None, :, None, :].expand(1, 20, 3, 3)
    pose = torch.zeros(1, 20, 6)
    smooth = losses.smoothness_loss(joints, path[None], pose, None, joined)
    assert float(smooth) < 1e-10 < float(losses.smoothness_loss(joints, path[None], pose))
    feet = path[None, :, None, :].expand(1, 20, 2, 3)
    stance = torch.ones(1, 20, 2, dtype=torch.bool)
    slow = losses.foot_skate_loss(feet, stance, FPS, joined)
    assert float(slow) < float(losses.foot_skate_loss(feet, stance, FPS)) / 5
    assert float(slow) == pytest.approx(float(((t[1] - t[0]) * FPS) ** 2), rel=1e-4)


def test_the_steps_leave_calm_frames_as_they_are_and_fix_the_rest(body, scene, sdf, clean_walk):
    """The clean walk, planted as `optimize_sequence` plants it, with 6 frames pushed into the desk: the default
    (windows) leaves every frame further than twice its margin from work exactly as it was and frees the pushed
    frames as the whole-motion optimisation does."""
    from scenemotion.optimize.footplant import plant_feet

    config = MotionOptimConfig()
    planted = plant_feet(body, scene.floor, *(x.numpy() for x in clean_walk), FPS, config.plant)
    pose, orient = (torch.as_tensor(np.asarray(x)) for x in (planted.pose, planted.global_orient))
    transl = np.asarray(planted.transl, dtype=np.float64)
    into = np.flatnonzero(np.abs(transl[:, 0] - 2.0) < 0.1)
    transl[into, 1] += 0.2 * np.sin(np.pi * (np.arange(len(into)) + 1) / (len(into) + 1))
    bad = torch.as_tensor(transl, dtype=torch.float32)
    ends, stance = [0, len(bad) - 1], planted.stance
    windowed = optimize_motion(body, sdf, scene.floor, pose, orient, bad, ends, config, FPS, stance)
    whole = optimize_motion(body, sdf, scene.floor, pose, orient, bad, ends,
                            MotionOptimConfig(window_margin_frames=0), FPS, stance)
    moved = ((windowed.transl - bad).norm(dim=-1) + (windowed.pose - pose).abs().amax(-1)).numpy()
    assert moved[into].min() > 0.01  # worked on
    far = np.ones(len(bad), bool)
    far[max(into.min() - 2 * config.window_margin_frames, 0):into.max() + 2 * config.window_margin_frames] = False
    assert far.sum() > len(bad) // 3 and moved[far].max() < 1e-6
    before = penetration_stats(body, sdf, pose[into], orient[into], bad[into])
    assert before.max_m > 0.05
    for out in (windowed, whole):
        desk = penetration_stats(body, sdf, out.pose[into], out.global_orient[into], out.transl[into])
        assert desk.max_m < 0.01


def test_the_compiled_jump_term_is_the_autograd_one() -> None:
    from scenemotion.optimize import fused, losses

    g = torch.Generator().manual_seed(2)
    v = (torch.randn(2, 40, 25, 3, generator=g, dtype=torch.float64) * 0.05).cumsum(1).requires_grad_()
    allowed = torch.rand(2, 39, 25, generator=g, dtype=torch.float64) * 0.06
    allowed[:, 7] = float("inf")  # a join of two stretches: nothing to hold there
    assert torch.autograd.gradcheck(lambda x: fused.jump_loss(x, allowed), (v,))
    fast, slow = fused.jump_loss(v, allowed), losses.jump_loss_reference(v, allowed)
    assert float(slow.detach().min()) > 0 and torch.allclose(fast, slow, rtol=1e-12)
    (g_fast,) = torch.autograd.grad(fast.sum(), v)
    (g_slow,) = torch.autograd.grad(slow.sum(), v)
    assert torch.allclose(g_fast, g_slow, rtol=1e-9, atol=1e-12)


def test_the_compiled_scene_terms_are_the_autograd_ones(sdf, scene) -> None:
    """Penetration and support through `fused.scene_terms` against `losses` through autograd, on points inside
    and outside the SDF's grid, in the desk, below the floor and floating, with part of them tolerated."""
    from scenemotion.optimize import fused, losses

    lookup, ground = GridSampleSDF(sdf), GroundHeight.from_floor(scene.floor)
    g = torch.Generator().manual_seed(3)
    lo, hi = lookup.centre - 1.1 * lookup.half_extent, lookup.centre + 1.1 * lookup.half_extent
    v = lo + (hi - lo) * torch.rand(2, 30, 40, 3, generator=g)
    v[..., 2] = v[..., 2] * 0.5 - 0.1  # the desk's height and below the floor
    v[1, :10, :, 2] = 0.05 + 0.3 * torch.rand(10, 40, generator=g)  # frames held by nothing: support works
    v[1, :10, :, :2] = torch.tensor([0.8, 0.7]) + 0.1 * torch.rand(10, 40, 2, generator=g)
    v.requires_grad_()
    tolerance = (torch.rand(40, generator=g) < 0.3).float() * 0.02
    pen, sup = fused.scene_terms(v, tolerance, lookup.numpy_arrays(torch.float32),
                                 ground.numpy_arrays(torch.float32), 0.02)
    d, h = lookup(v), v[..., 2] - ground(v[..., :2])
    pen_ref, sup_ref = losses.penetration_loss(d, h, tolerance), losses.support_loss(d, h, 0.02)
    assert float(pen_ref.detach().min()) > 0 and float(sup_ref.detach()[1]) > 0  # both terms have work
    assert torch.allclose(pen, pen_ref, rtol=1e-5) and torch.allclose(sup, sup_ref, rtol=1e-4, atol=1e-9)
    weights = torch.tensor([0.7, 1.3])
    (fast,) = torch.autograd.grad(((10 * pen + 100 * sup) * weights).sum(), v)
    (slow,) = torch.autograd.grad(((10 * pen_ref + 100 * sup_ref) * weights).sum(), v)
    assert float((fast - slow).abs().max()) < 1e-4 * float(slow.abs().max())
    # 12 active vertices per frame, read in place: as the autograd terms of the gathered vertices, gradients at
    # the active vertices only (a vertex active twice in a frame counts twice)
    active = torch.randint(0, 40, (2, 30, 12), generator=g)
    active[0, 0, :2] = 5
    pen, sup = fused.scene_terms(v, tolerance, lookup.numpy_arrays(torch.float32), ground.numpy_arrays(torch.float32),
                                 0.02, active=active)
    picked = torch.gather(v, 2, active[..., None].expand(-1, -1, -1, 3))
    d, h = lookup(picked), picked[..., 2] - ground(picked[..., :2])
    pen_ref = losses.penetration_loss(d, h, tolerance[active])
    sup_ref = losses.support_loss(d, h, 0.02)
    assert torch.allclose(pen, pen_ref, rtol=1e-5) and torch.allclose(sup, sup_ref, rtol=1e-4, atol=1e-9)
    (fast,) = torch.autograd.grad(((10 * pen + 100 * sup) * weights).sum(), v)
    (slow,) = torch.autograd.grad(((10 * pen_ref + 100 * sup_ref) * weights).sum(), v)
    assert float((fast - slow).abs().max()) < 1e-4 * float(slow.abs().max())
    untouched = torch.ones(2, 30, 40, dtype=torch.bool).scatter_(2, active, False)
    assert float(fast[untouched].abs().max()) == 0.0 and float(slow.abs().max()) > 0


def test_the_compiled_smoothing_is_the_torch_one() -> None:
    from scenemotion.optimize import fused
    from scenemotion.optimize.motion import smooth_in_time, temporal_kernel

    g = torch.Generator().manual_seed(4)
    x = torch.randn(2, 40, 5, generator=g, dtype=torch.float64, requires_grad=True)
    kernel = temporal_kernel(2.0, torch.float64)
    for segments in (None, [(0, 3), (3, 25), (25, 40)]):
        sources = fused.smoothing_sources(40, len(kernel) // 2, segments)
        fast, slow = fused.smooth_in_time(x, kernel.numpy(), sources), smooth_in_time(x, kernel, segments)
        assert torch.allclose(fast, slow, rtol=1e-12, atol=1e-12)
        assert torch.autograd.gradcheck(lambda y: fused.smooth_in_time(y, kernel.numpy(), sources), (x,))


def test_the_compiled_smoothness_term_is_the_autograd_one() -> None:
    """Joints, pelvis and pose code with spikes past the input's accelerations, with and without joins."""
    from scenemotion.optimize import losses

    g = torch.Generator().manual_seed(5)
    joints = (torch.randn(2, 30, 6, 3, generator=g, dtype=torch.float64) * 0.02).cumsum(1).requires_grad_()
    transl = (torch.randn(2, 30, 3, generator=g, dtype=torch.float64) * 0.01).cumsum(1).requires_grad_()
    pose = (torch.randn(2, 30, 12, generator=g, dtype=torch.float64) * 0.05).requires_grad_()
    acc0 = torch.rand(2, 28, 6, generator=g, dtype=torch.float64) * 0.01
    joined = torch.ones(29, dtype=torch.bool)
    joined[[4, 17]] = False
    for base, contiguous in ((None, None), (acc0, joined)):
        fast = losses.smoothness_loss(joints, transl, pose, base, contiguous)
        slow = losses.smoothness_loss_reference(joints, transl, pose, base, contiguous)
        assert torch.allclose(fast, slow, rtol=1e-12)
        spikes = losses.joint_acceleration(joints.detach()) - (0 if base is None else base) > losses.SPIKE_M
        assert spikes.any()  # the spike term has work
        grads = [torch.autograd.grad((x * torch.tensor([0.7, 1.3], dtype=x.dtype)).sum(), (joints, transl, pose))
                 for x in (fast, slow)]
        for a, b in zip(*grads):
            assert torch.allclose(a, b, rtol=1e-9, atol=1e-12)
        assert torch.autograd.gradcheck(lambda j, t, p: losses.smoothness_loss(j, t, p, base, contiguous),
                                        (joints, transl, pose))


def test_on_a_noisy_floor_millimetres_into_its_noise_give_the_steps_no_work(body, scene, sdf, clean_walk,
                                                                           monkeypatch):
    """The planted walk over a ground map with scan-like noise (3 mm Gaussian per cell, as `make-room --scan`'s
    floors have): the map's roughness reads the noise (0 on the shell's flat floor); the frames that need work
    because a sole lies within the noise of the map fall to a fraction of those counted without the allowance."""
    from scenemotion.optimize import motion as optim
    from scenemotion.optimize.footplant import plant_feet

    flat = GroundHeight.from_floor(scene.floor)
    assert flat.roughness_m() == 0.0
    noise = np.random.default_rng(0).normal(0.0, 0.003, tuple(flat.heights.shape))
    noisy = GroundHeight(flat.heights + torch.as_tensor(noise, dtype=flat.heights.dtype), flat.origin_xy,
                         flat.cell_m, flat.default_z)
    assert 0.0025 < noisy.roughness_m() < 0.0045
    config = MotionOptimConfig()
    planted = plant_feet(body, scene.floor, *(x.numpy() for x in clean_walk), FPS, config.plant)
    pose, orient, transl = (torch.as_tensor(np.asarray(x))[None] for x in
                            (planted.pose, planted.global_orient, planted.transl))
    anchors = torch.zeros(pose.shape[:2], dtype=torch.bool)
    stance = torch.as_tensor(planted.stance)[None]

    def needing_work(ground) -> int:
        objective = optim.MotionObjective(body, sdf, ground, pose, orient, transl, anchors, config, FPS, stance)
        return int(objective.needs_work().sum())

    on_flat, with_allowance = needing_work(flat), needing_work(noisy)
    monkeypatch.setattr(optim, "WINDOW_NOISE_ALLOWANCE", 0.0)
    without = needing_work(noisy)
    assert needing_work(flat) == on_flat  # the allowance is nothing on a flat floor
    assert without > 0.5 * pose.shape[1] and with_allowance < 0.5 * without, (on_flat, with_allowance, without)
