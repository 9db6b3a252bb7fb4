"""Planted feet (`scenemotion.optimize.footplant`): a gliding walk gets stance feet that stay put on the floor,
steps of human length, and legs that reach them; bodies that are not on their feet are left alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scenemotion.body.pose_code import yaw_6d
from scenemotion.config import DEFAULT_FOOT_PLANT
from scenemotion.metrics.gait import leg_length_m, motion_gait_stats, steady_walking, summarize_gait
from scenemotion.optimize.footplant import forward, free_footprint, leg_rig, plant_feet, schedule_run, sixd_to_rotmat

FPS = 30.0


def _gliding_walk(body, seconds: float = 4.0, speed: float = 0.8, floor_z: float = 0.0):
    """The rest pose carried along +x at `speed` (0.5 s standing before and after, easing in and out over
    0.5 s), facing +x: both feet glide."""
    t = int(seconds * FPS)
    pose = body.identity_pose(t).numpy()
    yaw = np.pi / 2  # the rest body faces −y; +90° about z turns it to face +x
    orient = yaw_6d(torch.full((t,), yaw)).numpy()
    transl = np.repeat(body.rest_transl.numpy()[None], t, 0).astype(np.float64)
    transl[:, 2] += floor_z
    time = np.arange(t) / FPS
    v = speed * np.clip(np.minimum(time - 0.5, seconds - 0.5 - time) / 0.5, 0.0, 1.0)
    transl[:, 0] += np.concatenate([[0.0], np.cumsum(v[1:]) / FPS])
    return pose, orient, transl


def _joints(body, pose, orient, transl) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(orient, dtype=torch.float32),
                   torch.as_tensor(transl, dtype=torch.float32))
    return out.joints.numpy(), out.vertices.numpy()


def _gait(body, joints: np.ndarray) -> dict[str, float]:
    labels = steady_walking(joints, np.full(len(joints), "walk"), body.joint_names, FPS, 0.0,
                            float(body.rest_transl[2]))
    return summarize_gait(motion_gait_stats(joints, labels, body.joint_names, FPS, 0.0,
                                            leg_length_m(body.joint_names, body.rest_joints.numpy())))


@pytest.fixture(scope="module")
def walk(body):
    pose, orient, transl = _gliding_walk(body)
    planted = plant_feet(body, 0.0, pose, orient, transl, FPS)
    return (pose, orient, transl), planted


def test_the_rig_kinematics_reproduce_the_body_model(body) -> None:
    pose, orient, transl = _gliding_walk(body, 1.0)
    pose = pose + 0.05 * np.sin(np.arange(pose.size).reshape(pose.shape))  # some bend in every bone
    rig = leg_rig(body)
    _, pos = forward(rig, sixd_to_rotmat(pose.reshape(len(pose), -1, 6)), sixd_to_rotmat(orient), transl)
    joints, _ = _joints(body, pose, orient, transl)
    np.testing.assert_allclose(pos, joints, atol=1e-4)


def test_a_gliding_walk_gets_feet_planted_on_the_floor(body, walk) -> None:
    (pose, orient, transl), planted = walk
    before, _ = _joints(body, pose, orient, transl)
    after, verts = _joints(body, planted.pose, planted.global_orient, planted.transl)
    rig = leg_rig(body)
    for f, side in enumerate(("left", "right")):
        ankle = rig.legs[side].ankle
        still = planted.stance[1:, f] & planted.stance[:-1, f]
        assert still.mean() > 0.3  # a good share of the walk each foot is flat on the floor ...
        moves = np.linalg.norm(np.diff(after[:, ankle], axis=0), axis=1)[still]
        assert moves.max() < 1e-3  # ... and then does not move
        height = after[planted.stance[:, f], ankle, 2] - rig.legs[side].ankle_height_m
        np.testing.assert_allclose(height, 0.0, atol=2e-3)  # on the floor, not above it
        glide = np.linalg.norm(np.diff(before[:, ankle], axis=0), axis=1)
        cruising = still & (np.linalg.norm(np.diff(transl[:, :2], axis=0), axis=1) * FPS > 0.75)
        assert cruising.sum() > 10 and glide[cruising].min() > 0.02  # where the input foot glided 2.7 cm a frame
    assert verts[:, :, 2].min() > -0.01  # no foot through the floor


def test_the_planted_walk_has_human_gait_statistics_and_the_glide_has_none(body, walk) -> None:
    (pose, orient, transl), planted = walk
    glide = _gait(body, _joints(body, pose, orient, transl)[0])
    steps = _gait(body, _joints(body, planted.pose, planted.global_orient, planted.transl)[0])
    # CMU subject 1 (benchmarks/gait.py): stance ratio 0.46, 0.67 leg lengths a step, mid-stance ankle 0.065 m/s
    assert not glide["stance_ratio"] > 0.1  # NaN or ~0: the gliding feet never plant
    assert 0.31 <= steps["stance_ratio"] <= 0.69
    assert 0.45 <= steps["step_length_legs"] <= 1.0
    assert steps["mid_stance_speed_mps"] < 0.05
    assert steps["alternation"] < -0.5  # the feet take turns
    assert 0.14 <= steps["swing_height_m"] <= 0.32


def test_the_leg_ik_puts_the_ankle_on_its_target(body, walk) -> None:
    _, planted = walk
    after, _ = _joints(body, planted.pose, planted.global_orient, planted.transl)
    rig = leg_rig(body)
    for f, side in enumerate(("left", "right")):
        held = planted.targets.weight[:, f] >= 1.0
        err = np.linalg.norm(after[held, rig.legs[side].ankle] - planted.targets.ankle[held, f], axis=1)
        assert err.max() < 2e-3


def test_the_same_motion_gives_the_same_feet(body, walk) -> None:
    (pose, orient, transl), planted = walk
    again = plant_feet(body, 0.0, pose, orient, transl, FPS)
    assert np.array_equal(again.pose, planted.pose) and np.array_equal(again.transl, planted.transl)


def test_a_lying_body_is_left_as_it_is(body) -> None:
    t = 60
    pose = body.identity_pose(t).numpy()
    lying = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # on its back, head along −y
    orient = np.repeat(np.concatenate([lying[:, 0], lying[:, 1]])[None], t, 0)
    transl = np.tile([1.0, 1.0, 0.55], (t, 1)) + np.linspace(0, 0.3, t)[:, None] * [1, 0, 0]
    out = plant_feet(body, 0.0, pose, orient, transl, FPS)
    np.testing.assert_allclose(out.pose, pose, atol=1e-6)
    np.testing.assert_allclose(out.transl, transl, atol=1e-6)
    assert not out.stance.any()


def test_a_footprint_inside_furniture_moves_to_the_nearest_clear_floor(body) -> None:
    rig = leg_rig(body)
    lo, hi = np.array([0.8, -0.5, 0.0]), np.array([1.3, 0.5, 0.45])  # a 0.45 m high box

    def clearance(points: np.ndarray) -> np.ndarray:  # the box's SDF (a floor-free scene)
        q = np.maximum(lo - points, points - hi)
        return np.where(q.max(1) > 0, np.linalg.norm(np.maximum(q, 0), axis=1), q.max(1))

    ground = lambda xy: np.zeros(len(np.atleast_2d(xy)))  # noqa: E731
    moved = free_footprint(rig.legs["left"], ground, clearance, np.array([0.9, 0.0]), 0.0)
    assert moved[0] < 0.8 - 0.03 or moved[0] > 1.3 + 0.03 or abs(moved[1]) > 0.5  # out of the box ...
    assert np.linalg.norm(moved - [0.9, 0.0]) <= 0.45  # ... and near where it was
    clear = free_footprint(rig.legs["left"], ground, clearance, np.array([0.2, 0.0]), 0.0)
    np.testing.assert_array_equal(clear, [0.2, 0.0])  # a clear footprint stays


def test_planting_can_be_turned_off(body) -> None:
    pose, orient, transl = _gliding_walk(body, 1.5)
    out = plant_feet(body, 0.0, pose, orient, transl, FPS, DEFAULT_FOOT_PLANT.replace(enabled=False))
    np.testing.assert_allclose(out.pose, pose, atol=1e-6)


def _moves(vertices: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(vertices, axis=0), axis=-1).max(1)  # (T - 1,) largest vertex move per frame


def test_a_body_seated_on_a_bed_edge_keeps_its_legs(body) -> None:
    """On a 0.6 m bed edge the pelvis is three quarters of its standing height up, trunk upright: by height
    and tilt alone it would be "on its feet", and the legs were pulled down to footprints on the floor. Level
    thighs say it sits."""
    from scenemotion.body.pose_code import encode
    from scenemotion.datasets.corpus.poses import sit_pose

    t = 60
    local = sit_pose(tuple(body.bone_names), np.random.default_rng(0), seat_height_m=0.6).rotations
    pose = encode(torch.as_tensor(np.repeat(local[None], t, 0), dtype=torch.float32)).numpy()
    orient = body.identity_orient(t).numpy()
    transl = np.tile([1.0, 1.0, 0.75 * float(body.rest_transl[2])], (t, 1))
    out = plant_feet(body, 0.0, pose, orient, transl, FPS)
    np.testing.assert_allclose(out.pose, pose, atol=1e-6)
    assert not out.stance.any()


def test_legs_rebuilt_next_to_an_anchor_frame_fade_into_the_anchor_without_a_jump(body, walk) -> None:
    """An anchor in mid-walk keeps its input legs exactly; the rebuilt legs around it fade into them over a few
    frames instead of jumping in one (the 0.3 m knee jumps next to sit anchors)."""
    (pose, orient, transl), planted = walk
    anchor = 60
    out = plant_feet(body, 0.0, pose, orient, transl, FPS, anchor_frames=[anchor])
    np.testing.assert_allclose(out.pose[anchor], pose[anchor], atol=1e-6)
    _, v_in = _joints(body, pose, orient, transl)
    _, v_planted = _joints(body, planted.pose, planted.global_orient, planted.transl)
    _, v = _joints(body, out.pose, out.global_orient, out.transl)
    gap = np.abs(v_planted[anchor] - v_in[anchor]).max()
    assert gap > 0.05  # without the anchor the rebuilt legs there lie this far from the input's
    # no frame next to the anchor moves more than the rebuilt walk does anyway plus a share of that gap
    # (kept exactly at the anchor and rebuilt the frame before, the legs jumped the whole gap in one frame)
    near = _moves(v)[anchor - 8:anchor + 8]
    assert near.max() < _moves(v_planted)[anchor - 8:anchor + 8].max() + 0.25 * gap


def test_a_fading_target_moves_the_ankle_a_few_centimetres_per_frame() -> None:
    from scenemotion.optimize.footplant import rate_limited

    weight = np.zeros((60, 2))
    weight[10:50] = 1.0  # a step in, a step out
    reach = np.full((60, 2), 0.5)
    reach[:, 1] = 0.01  # a target 1 cm away may fade at once
    out = rate_limited(weight, reach, 0.04)
    assert np.all(out <= weight + 1e-12)
    assert np.abs(np.diff(out[:, 0])).max() <= 0.04 / 0.5 + 1e-12
    assert out[30, 0] == 1.0 and out[12, 0] < 0.5  # the middle keeps its full weight; the ends fade
    np.testing.assert_array_equal(out[:, 1], weight[:, 1])


def _knee_bend_deg(joints: np.ndarray, leg) -> np.ndarray:
    thigh, shin = joints[:, leg.knee] - joints[:, leg.hip], joints[:, leg.ankle] - joints[:, leg.knee]
    cos = (thigh * shin).sum(1) / np.linalg.norm(thigh, axis=1) / np.linalg.norm(shin, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_a_body_sunk_into_the_floor_comes_up_instead_of_bending_its_knees(body) -> None:
    """The completion network's rising and walking bodies often have their feet 5–18 cm into the floor;
    planting them on it used to bend the knees 20–40° more than the network's."""
    pose, orient, transl = _gliding_walk(body, seconds=6.0, speed=0.5)
    sunk = transl.copy()
    time = np.arange(len(sunk)) / FPS
    sunk[:, 2] -= 0.08 * np.clip(np.minimum(time - 2.2, 3.8 - time) / 0.3, 0.0, 1.0)  # 8 cm down from 2.5 s to 3.5 s
    rig = leg_rig(body)
    middle = (time > 2.6) & (time < 3.4)  # mid-walk, away from setting off and stopping
    upright = plant_feet(body, 0.0, pose, orient, transl, FPS)  # the same walk not sunk
    joints, _ = _joints(body, upright.pose, upright.global_orient, upright.transl)
    flat = upright.stance[middle]
    normal = np.median(np.concatenate([_knee_bend_deg(joints, rig.legs[s])[middle][flat[:, f]]
                                       for f, s in enumerate(("left", "right"))]))
    bends = {}
    for lift in (True, False):
        cfg = DEFAULT_FOOT_PLANT.replace(lift_sunk_body=lift)
        planted = plant_feet(body, 0.0, pose, orient, sunk, FPS, cfg)
        joints, verts = _joints(body, planted.pose, planted.global_orient, planted.transl)
        flat = planted.stance[middle]
        bends[lift] = np.concatenate([_knee_bend_deg(joints, rig.legs[s])[middle][flat[:, f]]
                                      for f, s in enumerate(("left", "right"))])
        assert verts[middle][:, :, 2].min() > -0.01  # either way the feet are on the floor, not in it
        if lift:  # the body rose by what it had sunk: its pelvis is where the walk not sunk has it
            assert np.abs(planted.transl[middle, 2] - upright.transl[middle, 2]).max() < 0.015
    assert np.median(bends[True]) < normal + 3.0  # the stance knees bend as in the walk not sunk ...
    assert np.median(bends[False]) > normal + 15.0  # ... not as they did, reaching down to the floor


@pytest.mark.parametrize("speed", [0.5, 0.8])
def test_setting_off_and_stopping_keep_the_pelvis_as_high_as_walking_does(body, speed: float) -> None:
    """The foot left standing at the start used to be held until it was a whole step further behind than
    in walking, and a stopping foot landed on its end footprint up to 0.7 m ahead of the pelvis: the pelvis
    came down 10–15 cm to reach them, twice what it does mid-walk."""
    pose, orient, transl = _gliding_walk(body, seconds=5.0, speed=speed)
    planted = plant_feet(body, 0.0, pose, orient, transl, FPS)
    drop = transl[:, 2] - planted.transl[:, 2]
    time = np.arange(len(drop)) / FPS
    walking = drop[(time > 1.5) & (time < 3.5)].max()
    assert drop[time <= 1.5].max() <= walking + 0.01
    assert drop[time >= 3.5].max() <= walking + 0.01
    assert walking < 0.09


def test_the_pelvis_is_lowest_when_a_foot_lands(body, walk) -> None:
    """The pelvis bob is phased to the steps: down at double support, just after a foot lands, up over the
    single stance leg (with the steps led, the bob kept its old phase and was up at double support)."""
    _, planted = walk
    bob, flat = planted.targets.bob, planted.stance
    landings = [t for f in range(2) for t in np.flatnonzero(flat[1:, f] & ~flat[:-1, f]) + 1
                if np.abs(bob[t - 10:t + 10]).max() > 0.5 * DEFAULT_FOOT_PLANT.pelvis_bob_m]  # mid-walk ones
    assert len(landings) >= 3
    after_landing = np.mean([bob[t:t + 5].mean() for t in landings])
    assert after_landing < -0.25 * DEFAULT_FOOT_PLANT.pelvis_bob_m


def test_no_step_while_the_pelvis_rises_from_a_seat(body) -> None:
    """Rising from a chair, the pelvis comes 0.35 m up and 0.3 m forward over feet that stay where they are,
    then the body walks off. Steps are laid along the pelvis's travel; travel while the legs stretch faster
    than in walking used to count too, and a foot swung 15 cm up mid-rise."""
    rig = leg_rig(body)
    ground = lambda xy: np.zeros(np.shape(xy)[:-1])  # noqa: E731
    rise, walk_frames = 30, 60
    n = rise + walk_frames
    u = np.clip(np.arange(n) / (rise - 1), 0.0, 1.0)
    ease = u * u * (3 - 2 * u)
    pelvis = np.zeros((n, 3))
    pelvis[:, 0] = 0.3 * ease + 0.8 / FPS * np.clip(np.arange(n) - rise, 0, None)  # then 0.8 m/s along +x
    pelvis[:, 2] = rig.pelvis_height_m - 0.35 * (1 - ease)
    ankle = np.zeros((n, 2, 3))  # the synthesized feet glide along under the pelvis, on the floor
    ankle[..., 0] = pelvis[:, None, 0] + 0.1
    ankle[:, 0, 1], ankle[:, 1, 1] = 0.09, -0.09
    ankle[..., 2] = rig.legs["left"].ankle_height_m
    yaw = np.full(n, -np.pi / 2)  # the body's left (its x axis) along +y: it faces +x
    config = DEFAULT_FOOT_PLANT.replace(upright_ratio=0.6)  # upright from the start: only the rise may stop steps
    lifted = {}
    for limit in (DEFAULT_FOOT_PLANT.step_max_stretch_mps, 1e3):
        targets, _, flat, _, _ = schedule_run(rig, ground, pelvis, yaw, np.ones(n, bool), ankle,
                                              np.zeros((n, 2)), FPS, config.replace(step_max_stretch_mps=limit))
        lifted[limit] = (targets[..., 2] - rig.legs["left"].ankle_height_m).max(1)  # the higher foot per frame
        assert flat[rise + 15:].any(0).all() and lifted[limit][rise + 15:].max() > 0.05  # it walks off after
    rising = np.arange(n) < rise - 5
    assert lifted[DEFAULT_FOOT_PLANT.step_max_stretch_mps][rising].max() < 0.01  # both feet stay down ...
    assert lifted[1e3][rising].max() > 0.05  # ... where they used to step
