"""Stage 3 networks: local piece frames, scene context on a real SDF, training clips, the Path Refiner +
Motion Synthesizer CVAEs (training lowers the loss, seeded sampling, "Ours*"), checkpoints.

Models are narrow (width 64, one layer) and clips synthetic (straight walks and a standing clip written
as an in-memory corpus), so the module runs in well under a minute.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemotion.anchors.actions import ANCHOR_ACTIONS
from scenemotion.body import load_body
from scenemotion.body.pose_code import (
    axis_angle_to_rotmat,
    encode,
    random_rotmat,
    rotmat_to_6d,
    rotmat_to_yaw,
    sixd_to_rotmat,
    yaw_6d,
    yaw_rotmat,
)
from scenemotion.completion.checkpoints import load_completion, save_completion
from scenemotion.completion.clips import anchor_labels, build_clips
from scenemotion.completion.context import EMPTY_POINT, Z_BAND_M, SceneSurface
from scenemotion.completion.frames import (
    WALK_YAW_LOCAL,
    local_frame,
    orient_to_local,
    orient_to_world,
    points_to_local,
    points_to_world,
    resample_planned,
    stack_frames,
    yaw_to_local,
    yaw_to_world,
)
from scenemotion.completion.model import MotionCompletion
from scenemotion.completion.train import evaluate, train_model
from scenemotion.config import CompletionConfig, CompletionTrainConfig
from scenemotion.errors import CheckpointError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.corpus import Corpus

from conftest import shell, table, write

M = 60
TINY = CompletionTrainConfig(steps=40, batch=8, lr=2e-3, warmup_steps=5, width=64, layers=1, heads=4, ff=128,
                             patch=3, dropout=0.0, eval_clips=8, seed=0)
COMPLETION = CompletionConfig(scene_points=64)


# ---- frames ----------------------------------------------------------------------------------------------


def test_frame_x_axis_runs_from_start_to_end_and_round_trips() -> None:
    start, end = np.array([1.0, 2.0, 0.95]), np.array([2.2, 3.6, 0.97])
    f = local_frame(start, end, start_yaw=0.3, floor_z=0.02)
    end_local = points_to_local(f, end)
    assert np.allclose(end_local[:2], [np.hypot(1.2, 1.6), 0.0], atol=1e-9)
    assert np.allclose(points_to_local(f, start), [0.0, 0.0, 0.93])
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 7, 3))
    assert np.allclose(points_to_world(f, points_to_local(f, p)), p)
    pt = torch.as_tensor(p)
    assert torch.allclose(points_to_world(f, points_to_local(f, pt)), pt)
    yaw = rng.uniform(-np.pi, np.pi, size=(4, 7))
    back = yaw_to_world(f, yaw_to_local(f, yaw))
    assert np.allclose(np.cos(back), np.cos(yaw)) and np.allclose(np.sin(back), np.sin(yaw))


def test_orientation_to_local_agrees_with_yaw_and_round_trips() -> None:
    f = local_frame(np.zeros(3), np.array([-1.0, 0.5, 0.0]), 0.0, 0.0)
    r = random_rotmat((16,), seed=1, dtype=torch.float64)
    o = rotmat_to_6d(r)
    local = orient_to_local(f, o)
    assert torch.allclose(orient_to_world(f, local), o)
    assert torch.allclose(local, rotmat_to_6d(yaw_rotmat(torch.tensor(-f.heading, dtype=torch.float64)) @ r))
    yl = rotmat_to_yaw(sixd_to_rotmat(local))
    assert torch.allclose(torch.cos(yl), torch.cos(yaw_to_local(f, rotmat_to_yaw(r))), atol=1e-9)
    assert np.allclose(orient_to_world(f, orient_to_local(f, o.numpy())), o.numpy())


def test_short_piece_frame_faces_the_start_body_and_batched_frames_apply_per_item() -> None:
    yaw0 = 2.0
    f = local_frame(np.array([1.0, 1.0, 1.0]), np.array([1.03, 1.0, 1.0]), yaw0, 0.0)
    assert math.isclose(float(yaw_to_local(f, np.array(yaw0))), WALK_YAW_LOCAL, abs_tol=1e-9)
    g = local_frame(np.zeros(3), np.array([0.0, 2.0, 0.0]), 0.0, 0.0)
    fb = stack_frames([f, g])
    p = np.random.default_rng(2).normal(size=(2, 5, 3))
    loc = points_to_local(fb, p)
    assert np.allclose(loc[0], points_to_local(f, p[0])) and np.allclose(loc[1], points_to_local(g, p[1]))
    assert np.allclose(points_to_world(fb, loc), p)
    o = torch.randn(2, 5, 6, dtype=torch.float64)
    assert torch.allclose(orient_to_local(fb, o)[1], orient_to_local(g, o[1]))


def test_resampled_plan_is_uniform_in_arc_length_and_faces_along_a_straight_path() -> None:
    f = local_frame(np.array([1.0, 1.0, 0.9]), np.array([1.0, 3.0, 0.9]), 0.0, 0.0)
    xy = np.array([[1.0, 1.0], [1.0, 1.5], [1.0, 3.0]])
    walk_yaw = np.full(3, math.atan2(1.0, 0.0) + math.pi / 2)  # facing +y in the world
    plan = resample_planned(f, xy, walk_yaw, 9)
    assert np.allclose(plan[:, 0], np.linspace(0, 2, 9), atol=1e-6) and np.allclose(plan[:, 1], 0, atol=1e-6)
    assert np.allclose(plan[:, 2:], [[math.cos(WALK_YAW_LOCAL), math.sin(WALK_YAW_LOCAL)]], atol=1e-6)


# ---- scene context -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    """<corpus dir>/rooms/room_a.ply: a 4 x 3 m room with a table in the middle."""
    d = tmp_path_factory.mktemp("corpus") / "rooms"
    d.mkdir()
    return write(shell(4.0, 3.0) + table((2.0, 1.5)), d / "room_a.ply")


@pytest.fixture(scope="module")
def scene(room: Path):
    return preprocess_scene(room, cache_root=room.parent / "cache")


def test_scene_points_lie_on_surfaces_inside_the_local_box(scene) -> None:
    surface = SceneSurface(scene)
    f = local_frame(np.array([1.0, 1.5, 0.95]), np.array([3.0, 1.5, 0.95]), 0.0, scene.floor.floor_z)
    pts = surface.points(f, 200, 1.0, torch.Generator().manual_seed(0), center_xy=(1.0, 0.0))
    assert pts.shape == (200, 3) and pts.dtype == np.float32
    assert (np.abs(pts[:, 0] - 1.0) <= 1.0 + 1e-5).all() and (np.abs(pts[:, 1]) <= 1.0 + 1e-5).all()
    assert (pts[:, 2] >= Z_BAND_M[0] - 1e-5).all() and (pts[:, 2] <= Z_BAND_M[1] + 1e-5).all()
    world = points_to_world(f, pts.astype(np.float64))
    assert (np.abs(scene.sdf.query(world)) <= scene.sdf.spec.voxel_m + 1e-4).all()
    # the table (top at 0.75 m, centred on the piece) is in the context
    assert (np.abs(pts[:, 2] - 0.73) < 0.06).sum() > 10
    again = surface.points(f, 200, 1.0, torch.Generator().manual_seed(0), center_xy=(1.0, 0.0))
    other = surface.points(f, 200, 1.0, torch.Generator().manual_seed(1), center_xy=(1.0, 0.0))
    assert np.array_equal(pts, again) and not np.array_equal(pts, other)
    far = local_frame(np.array([40.0, 40.0, 0.95]), np.array([41.0, 40.0, 0.95]), 0.0, 0.0)
    assert np.array_equal(surface.points(far, 5, 1.0, torch.Generator()), np.tile(EMPTY_POINT, (5, 1)))


# ---- clips -----------------------------------------------------------------------------------------------


def test_transition_frames_take_the_nearest_steady_label() -> None:
    labels = np.array(["stand", "stand_to_sit", "stand_to_sit", "stand_to_sit", "stand_to_sit", "sit", "unlabelled"])
    assert anchor_labels(labels).tolist() == ["stand", "stand", "stand", "sit", "sit", "sit", "sit"]
    assert anchor_labels(np.array(["lie_to_sit"])).tolist() == ["stand"]


def _walk(n: int, start: np.ndarray, direction: float, speed: float, body_bones: int, phase: float) -> dict:
    """A walk of n frames at 30 fps bending to its left (pelvis bob, swinging hips), facing its direction."""
    t = np.arange(n) / 30.0
    d = np.array([math.cos(direction), math.sin(direction)])
    left = np.array([-d[1], d[0]])
    xy = start[None] + (speed * t)[:, None] * d + (speed * 0.3 * np.sin(np.pi * t / t[-1]))[:, None] * left
    z = 0.95 + 0.02 * np.sin(2 * np.pi * 1.8 * t + phase)
    yaw = direction + math.pi / 2
    aa = np.zeros((n, body_bones, 3))
    aa[:, 0, 0] = 0.4 * np.sin(2 * np.pi * 0.9 * t + phase)
    aa[:, 1, 0] = -0.4 * np.sin(2 * np.pi * 0.9 * t + phase)
    pose = encode(axis_angle_to_rotmat(torch.as_tensor(aa))).numpy()
    orient = yaw_6d(torch.full((n,), yaw, dtype=torch.float64)).numpy()
    return {"transl": np.column_stack([xy, z]), "pose": pose, "global_orient": orient}


@pytest.fixture(scope="module")
def corpus() -> Corpus:
    """Six walks in room_a (a mesh exists) and one standing mocap sequence (no mesh): 80 frames each."""
    bones = 37
    seqs, n = [], 80
    for k in range(6):
        w = _walk(n, np.array([0.6 + 0.1 * k, 0.5 + 0.3 * k]), direction=0.3 * k - 0.6, speed=0.6 + 0.08 * k,
                  body_bones=bones, phase=k)
        seqs.append(("room_a", f"room_a/{k:03d}", "procedural", ["walk"] * 20 + ["stand"] * 40 + ["walk"] * 20, w))
    still = _walk(n, np.array([0.0, 0.0]), direction=1.0, speed=0.0, body_bones=bones, phase=0.0)
    seqs.append(("cmu_x", "cmu_x/000", "cmu", ["stand"] * n, still))
    cols: dict[str, list] = {k: [] for k in ("room_id", "sequence_id", "frame", "source", "action", "transl",
                                             "global_orient", "pose")}
    for rid, sid, src, acts, w in seqs:
        cols["room_id"] += [rid] * n
        cols["sequence_id"] += [sid] * n
        cols["frame"] += list(range(n))
        cols["source"] += [src] * n
        cols["action"] += acts
        for key in ("transl", "global_orient", "pose"):
            cols[key].append(w[key])
    arr = {k: np.concatenate(v) if isinstance(v[0], np.ndarray) else np.array(v) for k, v in cols.items()}
    total = len(arr["frame"])
    return Corpus(split=np.full(total, "train"), joints=np.zeros((total, 38, 3), np.float32),
                  max_penetration_m=np.zeros(total, np.float32), meta={"fps": 30.0},
                  **{k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in arr.items()})


@pytest.fixture(scope="module")
def clips(corpus: Corpus, room: Path, scene):
    return build_clips(corpus, room.parent.parent, frames=M, stride=10, scene_points=COMPLETION.scene_points,
                       context_half_m=1.5, seed=0, cache_root=room.parent / "cache")


def test_clips_are_in_their_local_frames_with_straight_planned_paths(clips) -> None:
    assert len(clips) == 7 * 3  # 80 frames: windows at 0, 10, 20 in each of 7 sequences
    assert np.allclose(clips.transl[:, 0, :2], 0.0, atol=1e-5)
    assert np.allclose(clips.transl[:, -1, 1], 0.0, atol=1e-5)  # the x axis runs through the end pelvis
    assert np.allclose(clips.planned[:, :, :2], np.linspace(0, 1, M)[None, :, None] * clips.transl[:, -1:, :2],
                       atol=1e-5)
    walking = clips.transl[:, -1, 0] > 0.1
    assert walking.sum() == 18
    # the plan of a moving clip faces along local +x; a standing clip's x axis is where its body faces
    assert np.allclose(clips.planned[walking, :, 2:], [0.0, 1.0], atol=1e-5)
    mocap = clips.room_id == "cmu_x"
    assert np.allclose(clips.yaw[mocap], WALK_YAW_LOCAL, atol=1e-4)
    world_yaw = clips.yaw[walking] + clips.heading[walking, None]
    k = np.array([int(sid.split("/")[1]) for sid in clips.sequence_id[walking]])
    assert np.allclose(np.cos(world_yaw), np.cos(0.3 * k - 0.6 + np.pi / 2)[:, None], atol=1e-4)
    assert np.allclose(np.sin(world_yaw), np.sin(0.3 * k - 0.6 + np.pi / 2)[:, None], atol=1e-4)
    assert (clips.scene[mocap] == np.asarray(EMPTY_POINT, np.float32)).all()
    assert not (clips.scene[~mocap] == np.asarray(EMPTY_POINT, np.float32)).all(axis=(1, 2)).any()
    assert set(clips.start_action) <= set(ANCHOR_ACTIONS) and set(clips.end_action) <= {"stand", "walk"}


# ---- model --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(clips):
    torch.set_num_threads(1)
    before = MotionCompletion(clips.pose.shape[2], ANCHOR_ACTIONS, M, TINY.width, TINY.layers, TINY.heads, TINY.ff,
                              TINY.latent, TINY.dropout, TINY.patch, init_seed=TINY.seed)
    before.set_normalisation(clips.target(), torch.as_tensor(clips.scene))
    model, metrics = train_model(clips, TINY, COMPLETION, log_every=10)
    return before, model, metrics


def _eval_loss(model: MotionCompletion, clips) -> float:
    model.eval()
    with torch.no_grad():
        return float(model.loss(clips.condition(), clips.target(), torch.Generator().manual_seed(5))[0])


def test_a_few_dozen_steps_lower_the_loss(trained, clips) -> None:
    before, model, metrics = trained
    assert _eval_loss(model, clips) < 0.6 * _eval_loss(before, clips)
    curve = metrics["curve"]
    assert curve[-1]["loss"] < curve[0]["loss"]


def test_sampling_repeats_for_a_seed_and_differs_across_seeds(trained, clips) -> None:
    model = trained[1]
    cond = clips.condition(np.arange(6))
    a = model.sample(cond, torch.Generator().manual_seed(3))
    b = model.sample(cond, torch.Generator().manual_seed(3))
    c = model.sample(cond, torch.Generator().manual_seed(4))
    for name in ("transl", "yaw", "canonical_orient", "pose"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    assert not torch.allclose(a.transl, c.transl) and not torch.allclose(a.pose, c.pose)
    assert a.transl.shape == (6, M, 3) and a.pose.shape == (6, M, clips.pose.shape[2])
    # 6D outputs are exact rotations
    r = sixd_to_rotmat(a.pose.reshape(-1, 6))
    assert torch.allclose(r.transpose(-1, -2) @ r, torch.eye(3).expand_as(r), atol=1e-5)
    assert torch.allclose(a.pose.reshape(-1, 6), rotmat_to_6d(r), atol=1e-6)


def test_without_the_path_refiner_the_trajectory_is_the_planned_path(trained, clips) -> None:
    model = trained[1]
    cond = clips.condition(np.arange(8))
    out = model.sample(cond, torch.Generator().manual_seed(0), path_refiner=False)
    assert torch.equal(out.transl[..., :2], cond.planned[..., :2])
    assert torch.allclose(out.yaw, torch.atan2(cond.planned[..., 3], cond.planned[..., 2]))
    assert torch.allclose(out.transl[:, 0, 2], cond.start_transl[:, 2])
    assert torch.allclose(out.transl[:, -1, 2], cond.end_transl[:, 2])
    refined = model.sample(cond, torch.Generator().manual_seed(0))
    assert not torch.allclose(refined.transl[..., :2], cond.planned[..., :2])
    snapped = model.sample(cond, torch.Generator().manual_seed(0), snap_ends=True)
    assert torch.allclose(snapped.transl[:, 0], cond.start_transl, atol=1e-5)
    assert torch.allclose(snapped.transl[:, -1], cond.end_transl, atol=1e-5)


def test_checkpoint_round_trip_gives_identical_samples(trained, clips, tmp_path) -> None:
    model = trained[1]
    path = save_completion(model, tmp_path, {"note": "test"})
    loaded, sha = load_completion(tmp_path)
    assert path.exists() and len(sha) == 64 and not loaded.training
    cond = clips.condition(np.arange(5))
    a = model.sample(cond, torch.Generator().manual_seed(9))
    b = loaded.sample(cond, torch.Generator().manual_seed(9))
    assert torch.equal(a.transl, b.transl) and torch.equal(a.pose, b.pose)


def test_missing_checkpoint_raises_with_a_hint(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="completion.train"):
        load_completion(tmp_path / "nowhere")


def test_evaluation_reports_finite_metrics_and_exact_ends_without_refiner(trained, clips) -> None:
    metrics = evaluate(trained[1], clips, TINY, body=load_body("anny", "lowres"))
    rec, star = metrics["reconstruction"], metrics["sampled_no_refiner"]
    assert all(np.isfinite(v) for v in rec.values())
    assert star["start_anchor_m"] < 1e-5 and star["end_anchor_m"] < 1e-5
    assert 0 < rec["mpjpe_m"] < 1.0


def test_features_no_training_clip_varies_come_out_at_their_training_value(trained, clips) -> None:
    """The walks rotate two bones about x; every other bone and those bones' other components never move
    (in a real corpus: move less than the std floor). Whatever the network outputs there (here its weights
    perturbed, as a network that learned the floor's noise), they come out at their training value exactly;
    the moving features still vary; `static_pose_features` tells the optimiser which features those are."""
    model = copy.deepcopy(trained[1])
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    d = clips.pose.shape[2]
    never = torch.as_tensor(clips.pose.reshape(-1, d).std(0) < 1e-6)
    assert torch.equal(model.static_pose_features(), never) and 0 < int(never.sum()) < d
    out = model.sample(clips.condition(np.arange(6)), torch.Generator().manual_seed(2))
    rest = torch.as_tensor(clips.pose.reshape(-1, d)[0])[never]
    assert torch.equal(out.pose[..., never], rest.expand_as(out.pose[..., never]))
    assert float(out.pose[..., ~never].std()) > 1e-3
