"""The procedural corpus: physically valid frames, every action in both splits, split by room, deterministic.

One small corpus (3 rooms x 0.5 min) is built once for the module; checks recompute the body mesh
from the stored pose code, orientation and translation, so they test what consumers will read.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scenemotion.config import CorpusConfig
from scenemotion.datasets.corpus.build import build_corpus
from scenemotion.geometry import preprocess_scene
from scenemotion.io.corpus import load_corpus, read_manifest
from scenemotion.io.layout import load_furniture

SMALL = CorpusConfig(rooms=3, minutes_per_room=0.5, episode_s=30.0, seed=0)
CORE = ("walk", "stand", "sit", "lie", "squat")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    cache = root / "cache"
    report = build_corpus(SMALL, root / "a", cache_root=cache)
    return root, cache, report


@pytest.fixture(scope="module")
def corpus(built):
    root, _, _ = built
    return load_corpus(root / "a")


@pytest.fixture(scope="module")
def meshes(corpus, body, built):
    """Vertices (T, V, 3) of every stored frame, recomputed from the stored pose."""
    with torch.no_grad():
        out = body(torch.tensor(corpus.pose), torch.tensor(corpus.global_orient), torch.tensor(corpus.transl))
    return out.vertices.numpy(), out.joints.numpy()


@pytest.fixture(scope="module")
def scenes(built, corpus):
    root, cache, _ = built
    out = {}
    for room in np.unique(corpus.room_id[corpus.source == "procedural"]):
        pre = preprocess_scene(root / "a" / "rooms" / f"{room}.ply", cache_root=cache)
        out[room] = (pre, load_furniture(root / "a" / "rooms" / f"{room}.furniture.json"))
    return out


def _frames_of(corpus, action):
    """Procedural frames of `action` (mocap frames have no room to check against)."""
    return np.flatnonzero((corpus.action == action) & (corpus.source == "procedural"))


def _inside_footprint(xy, items):
    from shapely.geometry import Point, Polygon

    return any(Polygon(i.footprint).contains(Point(*xy)) for i in items)


def test_stored_joints_match_the_body_posed_from_the_stored_pose(corpus, meshes):
    _, joints = meshes
    assert np.abs(joints - corpus.joints).max() < 1e-5


def test_sit_frames_rest_buttocks_on_a_seat_without_penetrating(corpus, meshes, scenes, body):
    verts, joints = meshes
    buttocks = body.parts["buttocks"].numpy()
    sit = _frames_of(corpus, "sit")
    assert len(sit) > 60
    for room in np.unique(corpus.room_id[sit]):
        pre, layout = scenes[room]
        frames = sit[corpus.room_id[sit] == room]
        sdf = pre.sdf.query(verts[frames])
        assert sdf.min() > -0.02 - 1e-4, f"{room}: a sit frame penetrates {-sdf.min():.3f} m"
        gap = np.abs(sdf[:, buttocks]).min(axis=1)
        assert gap.max() <= 0.03 + 1e-4, f"{room}: buttocks {gap.max():.3f} m from the seat"
        seats = [i for i in layout.items if i.label in ("chair", "sofa", "bed")]
        assert all(_inside_footprint(joints[f, 0, :2], seats) for f in frames[::10])


def test_walk_frames_keep_a_foot_on_the_floor_and_stance_feet_do_not_slide(corpus, meshes, scenes, body):
    verts, _ = meshes
    feet = [body.parts["left_foot"].numpy(), body.parts["right_foot"].numpy()]
    walk = _frames_of(corpus, "walk")
    assert len(walk) > 300
    floor = np.array([scenes[r][0].floor.floor_z for r in corpus.room_id[walk]])
    heights = np.stack([verts[walk][:, f, 2].min(axis=1) - floor for f in feet], axis=1)  # (W, 2)
    assert heights.min(axis=1).max() <= 0.03
    # stance: a foot within 1 cm of the floor in consecutive frames of one sequence; it may move < 2 cm per step
    for k, f in enumerate(feet):
        centre = verts[walk][:, f, :2].mean(axis=1)
        planted = heights[:, k] < 0.01
        start = 0
        worst = 0.0
        seq = corpus.sequence_id[walk]
        frame = corpus.frame[walk]
        for i in range(1, len(walk) + 1):
            broken = i == len(walk) or not planted[i] or seq[i] != seq[i - 1] or frame[i] != frame[i - 1] + 1
            if broken:
                run = np.flatnonzero(planted[start:i]) + start
                if len(run) > 1:
                    worst = max(worst, float(np.linalg.norm(centre[run] - centre[run[0]], axis=1).max()))
                start = i
        assert worst < 0.02, f"a stance foot slid {worst:.3f} m"


def test_no_joint_moves_faster_than_5_m_per_s(corpus, meshes):
    _, joints = meshes
    fps = corpus.meta["fps"]
    same = (corpus.sequence_id[1:] == corpus.sequence_id[:-1]) & (corpus.frame[1:] == corpus.frame[:-1] + 1)
    speed = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=1) * fps
    assert speed[same].max() < 5.0


def test_lie_frames_have_a_horizontal_torso_on_a_bed_or_sofa(corpus, meshes, scenes, body):
    _, joints = meshes
    names = list(body.joint_names)
    pelvis, neck = names.index("root"), names.index("neck01")
    lie = _frames_of(corpus, "lie")
    assert len(lie) > 60
    torso = joints[lie, neck] - joints[lie, pelvis]
    elevation = np.degrees(np.arcsin(np.abs(torso[:, 2]) / np.linalg.norm(torso, axis=1)))
    assert elevation.max() < 30.0
    for room in np.unique(corpus.room_id[lie]):
        _, layout = scenes[room]
        beds = [i for i in layout.items if i.label in ("bed", "sofa")]
        frames = lie[corpus.room_id[lie] == room]
        assert all(_inside_footprint(joints[f, pelvis, :2], beds) for f in frames[::10])


def _lie_transition_frames(corpus):
    """Per lie, the transition frames ('a_to_b') getting onto the bed or sofa and off it again: those between
    the last stand or walk frame before the lie run and the first one after it (lying down, getting up)."""
    out = []
    for seq in np.unique(corpus.sequence_id[corpus.source == "procedural"]):
        rows = np.flatnonzero(corpus.sequence_id == seq)
        rows = rows[np.argsort(corpus.frame[rows])]
        labels = corpus.action[rows]
        upright = np.isin(labels, ("stand", "walk"))
        lie = np.flatnonzero(labels == "lie")
        for start in lie[np.concatenate([[True], np.diff(lie) > 1])]:
            end = start
            while end + 1 < len(labels) and labels[end + 1] == "lie":
                end += 1
            before = np.flatnonzero(upright[:start])
            after = np.flatnonzero(upright[end + 1:]) + end + 1
            lo = before[-1] + 1 if len(before) else 0
            hi = after[0] if len(after) else len(labels)
            span = np.arange(lo, hi)
            out.append((rows[span], labels[span]))
    return out


def test_lying_down_and_getting_up_go_through_sitting_on_the_edge(corpus):
    lies = _lie_transition_frames(corpus)
    assert len(lies) >= 2
    for _, labels in lies:
        runs = [str(a) for k, a in enumerate(labels) if k == 0 or a != labels[k - 1]]
        assert runs[:4] == ["stand_to_sit", "sit", "sit_to_lie", "lie"], runs
        assert runs[-3:] == ["lie_to_sit", "sit", "sit_to_stand"], runs


def test_getting_onto_and_off_a_bed_keeps_the_body_on_its_support(corpus, meshes, built, scenes, body):
    """Lying down and getting up (every transition frame from standing to lying and back) rest the body on
    what is under it: the lowest vertex at most 5 cm above the surface straight below it (the placements
    allow their contact part 3 cm off the surface, plus 2 cm for the 5 cm SDF grid they measure with), no
    vertex deeper than 2 cm into the scene (the placements' own limit; + 2 mm for the float32 codes), and
    never both feet more than 20 cm off the floor while the pelvis is not over the bed or sofa (swing feet
    lift 3-5 cm, a shuffle 10 cm: both feet that high with nothing under the pelvis is a body in the air).
    The old single stand -> lie slerp swung the rigid body through the mattress (17 cm deep)."""
    import open3d as o3d
    import trimesh

    root, _, _ = built
    verts, joints = meshes
    feet = [body.parts["left_foot"].numpy(), body.parts["right_foot"].numpy()]
    lies = _lie_transition_frames(corpus)
    assert len(lies) >= 2
    casters = {}
    worst = {"float": 0.0, "depth": 0.0, "feet_up_off_bed": 0}
    for rows, labels in lies:
        rows = rows[np.char.find(labels.astype(str), "_to_") >= 0]
        room = corpus.room_id[rows[0]]
        pre, layout = scenes[room]
        if room not in casters:
            mesh = trimesh.load(root / "a" / "rooms" / f"{room}.ply", force="mesh")
            caster = o3d.t.geometry.RaycastingScene()
            caster.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
            casters[room] = caster
        v = verts[rows]
        rays = np.zeros((v.shape[0] * v.shape[1], 6), np.float32)
        rays[:, :3] = v.reshape(-1, 3) + np.array([0.0, 0.0, 0.02], np.float32)  # from 2 cm up: the allowed depth
        rays[:, 5] = -1.0
        down = casters[room].cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(v.shape[:2]) - 0.02
        floating = down.min(axis=1)
        depth = -pre.sdf.query(v).min(axis=1)
        beds = [i for i in layout.items if i.label in ("bed", "sofa")]
        lifted = np.stack([v[:, f, 2].min(axis=1) for f in feet], axis=1).min(axis=1) - pre.floor.floor_z > 0.20
        off_bed = np.array([not _inside_footprint(joints[r, 0, :2], beds) for r in rows])
        worst["float"] = max(worst["float"], float(floating.max()))
        worst["depth"] = max(worst["depth"], float(depth.max()))
        worst["feet_up_off_bed"] += int((lifted & off_bed).sum())
    assert worst["float"] <= 0.05 and worst["depth"] <= 0.022 and worst["feet_up_off_bed"] == 0, worst


def _transition_depths(corpus, scenes, body) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of squatting down, sitting down on a chair and getting up from either (procedural): how deep
    the deepest vertex is in the scene and how far the nearest one is from it."""
    labels = ("stand_to_squat", "squat_to_stand", "stand_to_sit", "sit_to_stand")
    rows = np.flatnonzero(np.isin(corpus.action, labels) & (corpus.source == "procedural"))
    assert len(rows) > 0
    with torch.no_grad():
        verts = body(torch.tensor(corpus.pose[rows]), torch.tensor(corpus.global_orient[rows]),
                     torch.tensor(corpus.transl[rows])).vertices.numpy()
    depth, gap = [], []
    for room in np.unique(corpus.room_id[rows]):
        here = corpus.room_id[rows] == room
        sdf = scenes[room][0].sdf.query(verts[here])
        depth.append(-sdf.min(axis=1))
        gap.append(np.abs(sdf).min(axis=1))
    return np.concatenate(depth), np.concatenate(gap)


@pytest.mark.slow  # builds a second small corpus (30-40 s): `make test-slow` (CI) runs it
def test_settled_transitions_keep_the_feet_out_of_the_floor(built, corpus, scenes, body):
    """`settle_transitions`: squatting down, sitting down on a chair and getting up keep every vertex within
    2 cm of the scene's surface (the placements' own limit; + 2 mm for the float32 codes) and the nearest one
    on the floor or the seat (5 cm: the SDF grid). The default blend eases the pelvis down in a straight line
    while the knees bend as the slerp goes: half way down, the feet are up to 11 cm into the floor."""
    root, cache, _ = built
    build_corpus(SMALL.replace(settle_transitions=True), root / "settled", cache_root=cache)
    assert read_manifest(root / "settled")["digest"] != read_manifest(root / "a")["digest"]  # other frames
    depth, gap = _transition_depths(load_corpus(root / "settled"), scenes, body)
    assert depth.max() <= 0.022, f"{(depth > 0.022).sum()} of {len(depth)} frames deeper, deepest {depth.max():.3f} m"
    assert gap.max() <= 0.05, f"a frame {gap.max():.3f} m off every surface"
    default, _ = _transition_depths(corpus, scenes, body)
    assert default.max() > 0.05  # the default corpus (the shipped models' data) sinks


def test_every_action_is_in_train_and_test_and_no_room_is_in_both(corpus):
    for split in ("train", "test"):
        actions = set(corpus.action[corpus.split == split])
        assert set(CORE) <= actions, (split, set(CORE) - actions)
    assert not set(corpus.room_id[corpus.split == "train"]) & set(corpus.room_id[corpus.split == "test"])


@pytest.mark.slow  # 20-35 s: `make test-slow` (CI) runs it
def test_the_same_seed_gives_an_identical_corpus_and_another_seed_does_not(built, tmp_path):
    root, cache, report = built
    again = build_corpus(SMALL, tmp_path / "b", cache_root=cache)
    assert again.manifest == report.manifest
    for f in sorted((root / "a" / "frames").rglob("*.parquet")):
        twin = tmp_path / "b" / f.relative_to(root / "a")
        assert twin.read_bytes() == f.read_bytes(), f.name



@pytest.mark.slow  # 20-35 s: `make test-slow` (CI) runs it
def test_another_seed_gives_other_motion_in_the_same_room(built, scenes, body):
    from scenemotion.datasets.corpus.build import plan_rooms, room_frames
    from scenemotion.datasets.corpus.placement import Poser

    plan = plan_rooms(SMALL)[0]
    pre, layout = scenes[plan.room_id]
    short = SMALL.replace(minutes_per_room=0.1)
    a = room_frames(pre, layout, Poser(body), plan, short)
    b = room_frames(pre, layout, Poser(body), plan, short.replace(seed=7))
    n = min(len(a.transl), len(b.transl))
    assert np.abs(a.transl[:n] - b.transl[:n]).max() > 0.5


def test_manifest_counts_match_the_stored_frames(built, corpus):
    root, _, _ = built
    manifest = read_manifest(root / "a")
    assert manifest["frames"] == len(corpus)
    for split in ("train", "test"):
        labels, counts = np.unique(corpus.action[corpus.split == split], return_counts=True)
        assert manifest["label_counts"][split] == dict(zip(labels.tolist(), counts.tolist()))
    # the digest covers what the frames are, not only how many: a corpus built by a changed generator (the
    # same rooms and counts, other motion) had the same digest, and caches keyed by it served the old one
    from scenemotion.digest import sha256_file, sha256_json
    from scenemotion.io.corpus import room_file

    for room in manifest["rooms"]:
        split = room["split"]
        assert room["frames_sha256"] == sha256_file(room_file(root / "a", split, room["room_id"]))
    assert manifest["digest"] == sha256_json({k: v for k, v in manifest.items() if k != "digest"})


def test_cmu_mocap_is_in_the_train_split_only_and_counted_in_the_manifest(built, corpus):
    root, _, _ = built
    manifest = read_manifest(root / "a")
    cmu = corpus.source == "cmu"
    if not cmu.any():
        pytest.skip("the Debian package assimp-testmodels (CMU clips) is not installed")
    assert set(corpus.split[cmu]) == {"train"}
    assert set(corpus.action[cmu]) <= {"walk", "stand", "squat"}
    assert manifest["sources"]["cmu"] == int(cmu.sum())
    assert manifest["sources"]["procedural"] + manifest["sources"]["cmu"] == len(corpus)
