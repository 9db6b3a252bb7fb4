"""The skinned `motion.glb`, the per-scene `room.glb` and the per-frame labels (issue 17) on a real populate
output: the shipped bedroom, sit then stand, shipped checkpoints, no optimisation (about 15 s, once)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemotion.body import load_body
from scenemotion.body.base import posed_body
from scenemotion.completion.labels import path_labels
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig
from scenemotion.datasets.corpus.episodes import LABELS
from scenemotion.errors import ConfigError
from scenemotion.pipeline.outputs import ensure_room_glb
from scenemotion.render.glb import decode_body_animation, read_glb, read_glb_json
from scenemotion.render.room_glb import ROOM_REFERENCE, room_source, write_room_glb
from scenemotion.render.skinned import rig_from_body, skinned_vertices, write_skinned_glb
from scenemotion.render.validate import summary, validate_glb, validator_package

ROOM = Path(__file__).resolve().parents[1] / "data" / "scenes" / "bedroom_0.ply"
ACTIONS = ("sit", "stand")
CONFIG: PopulateConfig = DEFAULT_POPULATE.replace(optimize=False, preview=False, export_vertices=True)
SAMPLE = Path("bedroom_0") / "sit-stand_seed0" / "sample_0"


def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's populate output folder (made on first use; a marker file says it is complete)."""
    base = tmp_path_factory.getbasetemp() / "exported_bedroom"
    if not (base / "done").exists():
        import scenemotion

        scenemotion.populate(ROOM, ACTIONS, 1, 0, CONFIG, out=base / "out", cache_root=str(base / "cache"))
        (base / "done").touch()
    return base / "out"


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return exported(tmp_path_factory)


@pytest.fixture(scope="module")
def npz(out) -> dict:
    with np.load(out / SAMPLE / "motion.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def body():
    return load_body("anny", "lowres")


def test_reposing_the_armature_from_the_file_gives_the_npz_vertices_within_1mm(out, npz, body) -> None:
    glb = read_glb(out / SAMPLE / "motion.glb")
    times, verts = skinned_vertices(glb)  # node TRS per key -> joint matrices -> inverse bind -> LBS, file only
    assert len(times) == len(npz["transl"]) and verts.shape == npz["vertices"].shape
    np.testing.assert_allclose(times * 30.0, np.arange(len(times)), atol=1e-4)  # keyframe k at k / 30 s
    err = np.linalg.norm(verts - npz["vertices"], axis=-1)
    assert err.max() < 1e-3, f"max vertex error {err.max() * 1e3:.3f} mm"
    doc = glb["json"]
    assert len(doc["skins"][0]["joints"]) == 38 and [n["name"] for n in doc["nodes"][1:39]] == list(npz["joint_names"])
    # every influence is kept (up to 9 per vertex: three JOINTS/WEIGHTS sets), not the top 4
    attrs = doc["meshes"][doc["nodes"][-1]["mesh"]]["primitives"][0]["attributes"]
    assert {"JOINTS_0", "JOINTS_1", "JOINTS_2", "WEIGHTS_2"} <= set(attrs)
    # the same through the generic reader the morph files use
    _, again = decode_body_animation(glb)
    np.testing.assert_array_equal(again, verts)


def test_a_400_frame_sample_is_under_1_mb_and_the_writer_is_deterministic(npz, body, tmp_path) -> None:
    idx = np.resize(np.arange(len(npz["transl"])), 400)  # the sample's frames, looped to 400
    rig = rig_from_body(body)
    args = (rig, npz["pose"][idx], npz["global_orient"][idx], npz["transl"][idx], 30.0)
    a = write_skinned_glb(tmp_path / "a.glb", *args, extras={"k": 1})
    b = write_skinned_glb(tmp_path / "b.glb", *args, extras={"k": 1})
    size = a.stat().st_size
    assert size <= 1_000_000, f"{size} bytes for 400 frames"
    assert a.read_bytes() == b.read_bytes()
    with torch.no_grad():
        _, ref = posed_body(body, npz["pose"][idx], npz["global_orient"][idx], npz["transl"][idx])
    assert np.linalg.norm(skinned_vertices(read_glb(a))[1] - ref, axis=-1).max() < 1e-3


def test_motion_glb_names_the_room_and_carries_labels_and_conventions(out, npz) -> None:
    doc = read_glb_json(out / SAMPLE / "motion.glb")
    extras = doc["asset"]["extras"]
    assert extras["room"] == ROOM_REFERENCE and (out / SAMPLE / extras["room"]).resolve() == out / "bedroom_0" / "room.glb"
    assert extras["frame_actions"] == list(npz["frame_actions"]) and extras["fps"] == 30.0
    assert extras["anchor_frames"] == list(npz["anchor_frames"]) and extras["actions"] == list(ACTIONS)
    runs = extras["label_runs"]
    assert runs[0]["start"] == 0 and runs[-1]["end"] == len(npz["transl"])
    assert all(r["end"] == s["start"] for r, s in zip(runs, runs[1:]))
    conv = extras["conventions"]
    assert conv == json.loads(str(npz["conventions"]))  # one description, in both files
    assert conv["up_axis"] == "+z" and conv["joint_names"][0] == "root" and "pelvis" in conv["root_joint"]
    assert conv["joint_parents"] == list(npz["joint_parents"]) and npz["joint_parents"][0] == -1
    room = read_glb_json(out / "bedroom_0" / "room.glb")
    assert room["nodes"][0]["rotation"] == doc["nodes"][0]["rotation"]  # the same z-up -> y-up root: they line up
    assert doc["animations"][0]["name"] == "motion" and not any("mesh" in n and n.get("name") == "room"
                                                                for n in doc["nodes"])


@pytest.mark.skipif(validator_package() is None, reason="gltf-validator not installed (make setup; needs npm)")
def test_khronos_validator_finds_no_issue_in_motion_and_room_files(out, npz, body, tmp_path) -> None:
    embedded = write_skinned_glb(tmp_path / "embedded.glb", rig_from_body(body), npz["pose"], npz["global_orient"],
                                 npz["transl"], 30.0, room=_room_mesh())
    for path in (out / SAMPLE / "motion.glb", out / "bedroom_0" / "room.glb", embedded):
        issues = validate_glb(path)["issues"]
        assert (issues["numErrors"], issues["numWarnings"], issues["numInfos"], issues["numHints"]) == (0, 0, 0, 0), \
            f"{path.name}: {summary(validate_glb(path))}"


def _room_mesh():
    import trimesh

    from scenemotion.geometry.scene import load_scene

    sc = load_scene(ROOM)
    return trimesh.Trimesh(sc.vertices, sc.faces, process=False)


def test_room_glb_is_written_once_per_scene_and_again_only_when_the_scene_changes(out, tmp_path) -> None:
    scene_out = shutil.copytree(out / "bedroom_0", tmp_path / "o" / "bedroom_0")
    path = scene_out / "room.glb"
    before = (path.read_bytes(), path.stat().st_mtime_ns, path.stat().st_ino)
    sha = read_glb_json(path)["asset"]["extras"]["source"]["scene_sha256"]
    ensure_room_glb(tmp_path / "o", ROOM, "bedroom_0", sha, CONFIG)  # up to date: untouched
    assert (path.read_bytes(), path.stat().st_mtime_ns, path.stat().st_ino) == before
    ensure_room_glb(tmp_path / "o", ROOM, "bedroom_0", "0" * 64, CONFIG)  # another scene file: rewritten
    assert path.stat().st_ino != before[2] and read_glb_json(path)["asset"]["extras"]["source"]["scene_sha256"] == "0" * 64
    again = write_room_glb(tmp_path / "again.glb", _room_mesh(), room_source(sha, ROOM.name, "z"))
    assert again.read_bytes() == before[0]  # the same scene gives the same bytes
    assert not [p for p in scene_out.iterdir() if p.name.startswith(".")]  # no temp file left


def test_frames_are_labelled_with_transitions_where_the_pelvis_goes_up(npz) -> None:
    labels = npz["frame_actions"].astype(str)
    assert set(labels) <= set(LABELS)
    assert {"sit", "sit_to_stand", "walk", "stand"} <= set(labels)
    pelvis = npz["joints"][:, 0, 2]
    sit, up, stand = (np.flatnonzero(labels == a) for a in ("sit", "sit_to_stand", "stand"))
    # the body is seated (pelvis low) on `sit` frames, upright on `stand` ones, and rises during sit_to_stand
    assert pelvis[stand].min() > pelvis[sit].max() + 0.15
    assert abs(pelvis[up[0]] - pelvis[sit].mean()) < 0.05 and abs(pelvis[up[-1] + 1] - pelvis[stand].mean()) < 0.15
    assert sit.max() < up.min() and up.max() < stand.min()  # in order: sit, get up, (walk), stand
    assert list(labels[npz["anchor_frames"]]) == list(ACTIONS)


def test_the_label_rule_names_getting_up_and_down_for_each_action() -> None:
    walk = ["walk"] * 4
    assert [list(p) for p in path_labels("sit", "lie", 3, 4)] == [["sit_to_stand"] * 4, walk,
                                                                  ["stand_to_sit"] * 2 + ["sit_to_lie"] * 2]
    assert [list(p) for p in path_labels("lie", "stand", 2, 4)] == [["lie_to_sit"] * 2 + ["sit_to_stand"] * 2, walk]
    assert [list(p) for p in path_labels("stand", "squat", 1, 5)] == [["stand_to_squat"] * 5]
    assert [list(p) for p in path_labels("sit", "sit", 1, 5)] == [["sit_to_stand"] * 3 + ["stand_to_sit"] * 2]
    assert [list(p) for p in path_labels("walk", "stand", 2, 3)] == [["walk"] * 3] * 2
    for a in ("sit", "lie", "squat"):
        assert set(path_labels(a, a, 2, 6)[0]) | set(path_labels(a, a, 2, 6)[1]) <= set(LABELS)


def test_output_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="glb_room"):
        DEFAULT_POPULATE.replace(glb_room="inline")
    with pytest.raises(ConfigError, match="glb_format"):
        DEFAULT_POPULATE.replace(glb_format="fbx")


BLENDER_CHECK = Path(__file__).resolve().parents[1] / "scenemotion" / "render" / "blender_check.py"


@pytest.mark.skipif(shutil.which("blender") is None, reason="blender not installed (apt-get install blender)")
def test_blender_imports_one_armature_with_one_action_that_poses_the_body(out, npz, tmp_path) -> None:
    report = tmp_path / "blender.json"
    done = subprocess.run(["blender", "-b", "--factory-startup", "-P", str(BLENDER_CHECK), "--",
                           str(out / SAMPLE / "motion.glb"), str(report)], capture_output=True, text=True, timeout=120)
    if done.returncode == 3:
        pytest.skip("Blender's Python has no numpy (apt-get install python3-numpy)")
    assert done.returncode == 0 and report.exists(), done.stdout[-2000:] + done.stderr[-2000:]
    r = json.loads(report.read_text())
    assert r["armatures"] == 1 and r["bones"] == [38] and len(r["actions"]) == 1
    assert r["action_frame_range"][0][1] - r["action_frame_range"][0][0] == len(npz["transl"]) - 1  # at 30 fps
    for frame, verts in r["frames"].items():  # Blender's own skinning of the armature, in our z-up world
        assert np.linalg.norm(np.asarray(verts) - npz["vertices"][int(frame)], axis=-1).max() < 1e-3
