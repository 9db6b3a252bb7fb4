"""Stage 1 anchors: placement on real SDFs of box rooms, the same-action penalty, optimisation, seeds, errors.

Models are tiny: a pose CVAE trained for a few hundred steps on hand-made poses (the corpus's pose
generators), and a Place Refiner trained on synthetic offsets, so the module runs in well under a minute.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemotion.anchors import ANCHOR_ACTIONS, AnchorModels, load_models, sample_anchors
from scenemotion.anchors.checkpoints import POSE_MODEL, REFINER_MODEL
from scenemotion.anchors.optimize import optimize_anchors
from scenemotion.anchors.placement import SceneContext
from scenemotion.anchors.train import pose_features, train_pose_cvae, train_refiner
from scenemotion.body.pose_code import encode, rotmat_to_6d
from scenemotion.config import DEFAULT_ANCHORS, DEFAULT_PREPROCESS, AnchorTrainConfig
from scenemotion.datasets.corpus.poses import lie_pose, lying_orientation, sit_pose, squat_pose, stand_pose
from scenemotion.errors import NoPlacementError, UnknownActionError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.checkpoints import save_checkpoint

from conftest import box, shell, table, write

PLAIN = DEFAULT_ANCHORS.replace(refiner=False, optimize=False)
SEAT_H = 0.45


def chair(cx: float, cy: float, facing_y: float = -1.0) -> list:
    """A solid 0.45 m seat block with a backrest on the side opposite `facing_y` (±1: the sitter faces ±y)."""
    back_y = cy - facing_y * 0.2
    return [box([0.45, 0.45, SEAT_H], [cx, cy, SEAT_H / 2]), box([0.45, 0.05, 0.5], [cx, back_y, SEAT_H + 0.25])]


@pytest.fixture(scope="module")
def models(body) -> AnchorModels:
    rng = np.random.default_rng(0)
    bones = tuple(body.bone_names)
    rows, orients, acts = [], [], []
    for a in ANCHOR_ACTIONS:
        for i in range(48):
            if a == "sit":
                p, r = sit_pose(bones, rng), np.eye(3)
            elif a == "lie":
                p, r = lie_pose(bones, rng, side=False), lying_orientation(False)
            elif a == "squat":
                p, r = squat_pose(bones, rng), np.eye(3)
            else:
                p, r = stand_pose(bones, rng), np.eye(3)
            rows.append(p.rotations)
            orients.append(r)
            acts.append(a)
    code = encode(torch.as_tensor(np.stack(rows), dtype=torch.float32)).numpy()
    orient = rotmat_to_6d(torch.as_tensor(np.stack(orients), dtype=torch.float32)).numpy()
    x, _ = pose_features(orient, code)
    torch.manual_seed(0)
    pose_model, _ = train_pose_cvae(x, np.array(acts), AnchorTrainConfig(steps=300, batch=128))
    return AnchorModels(pose=pose_model)


@pytest.fixture(scope="module")
def rooms(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("anchor_rooms")
    cache = d / "cache"
    specs = {
        "one_chair": shell(4.0, 3.0) + chair(1.0, 1.5),
        "three_chairs": shell(5.0, 4.0) + chair(1.0, 1.0) + chair(2.5, 3.0, facing_y=-1.0) + chair(4.0, 1.0),
        "table": shell(4.0, 3.0) + table((2.0, 1.5)),
    }
    return {name: preprocess_scene(write(parts, d / f"{name}.ply"), DEFAULT_PREPROCESS, cache_root=cache)
            for name, parts in specs.items()}


def _nearest_chair(xy: np.ndarray, chairs: list[tuple[float, float]]) -> tuple[int, float]:
    d = np.linalg.norm(np.asarray(chairs) - xy[None], axis=1)
    return int(d.argmin()), float(d.min())


def test_sit_lands_on_the_chair(rooms, models, body):
    anchors = sample_anchors(rooms["one_chair"], ["sit"], 4, 0, PLAIN, models=models, body=body)
    for k in range(4):
        pelvis = anchors.transl[k, 0]
        assert np.linalg.norm(pelvis[:2] - [1.0, 1.5]) < 0.3, pelvis
        assert pelvis[2] > SEAT_H, pelvis


def test_stand_lands_on_free_floor(rooms, models, body):
    scene = rooms["one_chair"]
    anchors = sample_anchors(scene, ["stand"], 4, 1, PLAIN, models=models, body=body)
    ctx = SceneContext(scene)
    for k in range(4):
        pelvis, feet = anchors.transl[k, 0], anchors.contact_xy[k, 0]
        _, ok = ctx.support_height("stand", feet[None], PLAIN)
        assert ok[0], f"feet at {feet} are not on walkable floor"
        assert 0.7 < pelvis[2] < 1.2
        assert anchors.joints[k, 0, :, 2].min() < 0.15, "feet off the floor"
        assert np.abs(pelvis[:2] - [1.0, 1.5]).max() > 0.3, "stood on the chair"
        with torch.no_grad():
            out = body(torch.as_tensor(anchors.pose[k]), torch.as_tensor(anchors.global_orient[k]),
                       torch.as_tensor(anchors.transl[k]))
        assert (scene.sdf.query(out.vertices.numpy()) < -0.02).mean() < 0.01, "stand anchor penetrates the scene"


def test_three_sit_anchors_use_two_chairs(rooms, models, body):
    chairs = [(1.0, 1.0), (2.5, 3.0), (4.0, 1.0)]
    anchors = sample_anchors(rooms["three_chairs"], ["sit", "sit", "sit"], 2, 0, PLAIN, models=models, body=body)
    for k in range(2):
        used = set()
        for i in range(3):
            c, dist = _nearest_chair(anchors.transl[k, i, :2], chairs)
            assert dist < 0.35
            used.add(c)
        assert len(used) >= 2, f"sample {k}: all sit anchors on chair(s) {used}"


def test_optimisation_lowers_penetration(rooms, models, body):
    scene = rooms["one_chair"]
    anchors = sample_anchors(scene, ["sit", "stand"], 2, 3, PLAIN, models=models, body=body)
    pose = torch.as_tensor(anchors.pose.reshape(-1, anchors.pose.shape[-1]))
    orient = torch.as_tensor(anchors.global_orient.reshape(-1, 6))
    transl = torch.as_tensor(anchors.transl.reshape(-1, 3)) - torch.tensor([0.0, 0.0, 0.06])  # sink 6 cm
    mask = torch.zeros(len(pose), body.num_vertices, dtype=torch.bool)
    for b, a in enumerate(list(anchors.actions) * 2):
        mask[b, body.parts["buttocks" if a == "sit" else "soles"]] = True
    sdf = SceneContext(scene).torch_sdf

    def penetration(p, o, t):
        with torch.no_grad():
            return float(torch.relu(-sdf(body(p, o, t).vertices)).mean())

    before = penetration(pose, orient, transl)
    res = optimize_anchors(body, sdf, pose, orient, transl, mask, DEFAULT_ANCHORS)
    after = penetration(res.pose, res.global_orient, res.transl)
    assert res.loss_after < res.loss_before
    assert after < 0.5 * before, (before, after)


def test_same_seed_gives_the_same_anchors(rooms, models, body):
    config = DEFAULT_ANCHORS.replace(refiner=False)
    a = sample_anchors(rooms["three_chairs"], ["sit", "stand"], 2, 7, config, models=models, body=body)
    b = sample_anchors(rooms["three_chairs"], ["sit", "stand"], 2, 7, config, models=models, body=body)
    c = sample_anchors(rooms["three_chairs"], ["sit", "stand"], 2, 8, config, models=models, body=body)
    for name in ("pose", "global_orient", "transl", "joints"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.transl, c.transl)


def test_unknown_action_lists_the_known_ones(rooms, models, body):
    with pytest.raises(UnknownActionError, match="dance.*sit"):
        sample_anchors(rooms["one_chair"], ["sit", "dance"], 1, 0, PLAIN, models=models, body=body)


def test_no_seat_for_sit_is_an_error_naming_the_action(rooms, models, body):
    with pytest.raises(NoPlacementError, match="'sit'.*no seat"):
        sample_anchors(rooms["table"], ["stand", "sit"], 1, 0, PLAIN, models=models, body=body)
    with pytest.raises(NoPlacementError, match="'lie'"):
        sample_anchors(rooms["one_chair"], ["lie"], 1, 0, PLAIN, models=models, body=body)


@pytest.fixture(scope="module")
def checkpoint_dir(tmp_path_factory, models) -> Path:
    """Pose CVAE + a Place Refiner trained for a few steps on synthetic offsets, saved as checkpoints."""
    d = tmp_path_factory.mktemp("ckpt")
    pose = models.pose
    n, rng = 256, np.random.default_rng(0)
    from scenemotion.anchors.cvae import refiner_anchor_dim

    bps = rng.random((n, 1024)).astype(np.float32)
    anchor = rng.standard_normal((n, refiner_anchor_dim(pose.pose_dim, len(ANCHOR_ACTIONS)))).astype(np.float32)
    target = (rng.standard_normal((n, 3)) * [0.04, 0.04, 0.2]).astype(np.float32)
    ref, _ = train_refiner(bps, anchor, target, pose.pose_dim, AnchorTrainConfig(steps=30, batch=64))
    side = {"corpus_digest": "test", "training_config": {}}
    save_checkpoint(pose, POSE_MODEL, d, {"pose_dim": pose.pose_dim, "actions": list(ANCHOR_ACTIONS)}, side)
    save_checkpoint(ref, REFINER_MODEL, d, {"pose_dim": ref.pose_dim, "actions": list(ANCHOR_ACTIONS), "bps_dim": 1024,
                                       "stride_m": ref.stride_m, "yaws": ref.yaws}, side)
    return d


def test_full_pipeline_with_refiner_and_optimisation_from_checkpoints(rooms, checkpoint_dir, body):
    config = DEFAULT_ANCHORS.replace(checkpoint_dir=str(checkpoint_dir))
    loaded = load_models(checkpoint_dir)
    assert set(loaded.digests) == {POSE_MODEL, REFINER_MODEL}
    anchors = sample_anchors(rooms["three_chairs"], ["sit", "stand", "squat"], 2, 0, config, body=body)
    assert anchors.pose.shape == (2, 3, body.pose_dim)
    assert anchors.joints.shape == (2, 3, body.num_joints, 3)
    assert anchors.meta["optimization"]["loss_after"] <= anchors.meta["optimization"]["loss_before"]
    assert json.loads((checkpoint_dir / f"{POSE_MODEL}.json").read_text())["corpus_digest"] == "test"


def test_missing_checkpoint_says_how_to_train(tmp_path):
    from scenemotion.errors import CheckpointError

    with pytest.raises(CheckpointError, match="scenemotion.anchors.train"):
        load_models(tmp_path)


def test_cli_writes_anchors_and_plot(tmp_path, checkpoint_dir):
    from typer.testing import CliRunner

    from scenemotion.cli import app

    scene = write(shell(4.0, 3.0) + chair(1.0, 1.5), tmp_path / "room.ply")
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["anchors", str(scene), "--actions", "sit,stand", "--samples", "1", "--seed", "2",
                                      "--out", str(out), "--checkpoints", str(checkpoint_dir),
                                      "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 0, result.output
    data = np.load(out / "anchors.npz")
    assert data["transl"].shape == (1, 2, 3)
    assert json.loads((out / "anchors.json").read_text())["actions"] == ["sit", "stand"]
    assert (out / "anchors.png").stat().st_size > 1000
    bad = CliRunner().invoke(app, ["anchors", str(scene), "--actions", "fly", "--out", str(out),
                                   "--checkpoints", str(checkpoint_dir), "--cache", str(tmp_path / "cache")])
    assert bad.exit_code == 2 and "unknown action 'fly'" in bad.output


def test_compiled_coarse_scores_equal_the_numpy_terms_with_labels_and_a_bed(tmp_path, sample_room):
    """`score_candidates`' compiled pass against `_terms(exact=False)` on the shipped bedroom (labels, a bed) for
    body-sized point clouds all over it: the same voxels, so equal up to the float32 sums numpy makes."""
    from scenemotion.anchors import placement

    ctx = SceneContext(preprocess_scene(sample_room, DEFAULT_PREPROCESS, cache_root=tmp_path / "cache"), "bedroom_0")
    assert ctx.scene.labels is not None and ctx.support_mask("bed", DEFAULT_ANCHORS).any()
    rng = np.random.default_rng(0)
    lo, hi = ctx.scene.sdf.spec.origin, ctx.scene.sdf.spec.origin + 0.05 * np.array(ctx.scene.sdf.spec.shape)
    rotated = (rng.normal(0, [0.15, 0.15, 0.4], (3, 300, 3)) + [0, 0, 0.5]).astype(np.float32)  # (Y, S, 3)
    transl = rng.uniform(lo - 0.3, [*(hi[:2] + 0.3), lo[2] + 1.0], (2000, 3)).astype(np.float32)
    yaw_of = rng.integers(0, 3, len(transl))
    is_contact = np.zeros(300, bool)
    is_contact[rng.choice(300, 40, replace=False)] = True
    for action in ("sit", "lie", "stand"):
        got = [np.empty(len(transl)) for _ in range(4)]
        placement._coarse_terms(ctx, rotated, transl, yaw_of, is_contact, action, DEFAULT_ANCHORS, *got)
        want = placement._terms(ctx, rotated[yaw_of] + transl[:, None], is_contact, action, False, DEFAULT_ANCHORS)[:4]
        for name, g, w in zip(("contact", "penetration", "semantic", "on support"), got, want):
            assert np.allclose(g, w, rtol=1e-5, atol=1e-7), (action, name, np.abs(g - w).max())
        assert np.ptp(got[1]) > 0.01 and (action != "lie" or 0 < got[3].mean() < 1)  # the terms vary over the room
    assert (got[2] > 0).any()  # some lie candidates are on the wrong furniture or over no bed
