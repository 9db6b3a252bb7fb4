"""`populate` end to end on a shipped sample room: every stage, every output file, with tiny trained
completion networks (trained here for a few steps on a tiny corpus) beside the shipped stage-1/2 checkpoints."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest
import torch

from scenemotion.body import load_body
from scenemotion.body.base import posed_body
from scenemotion.body.pose_code import sixd_to_rotmat
from scenemotion.completion.checkpoints import save_completion
from scenemotion.completion.clips import build_clips
from scenemotion.completion.root_rotation import MAX_ROOT_TURN_DEG, turn_angles
from scenemotion.completion.train import train_model
from scenemotion.config import DEFAULT_POPULATE, CompletionTrainConfig
from scenemotion.errors import UnknownActionError
from scenemotion.io.checkpoints import resolve_checkpoint_dir
from scenemotion.io.corpus import load_corpus
from scenemotion.pipeline import load_pipeline_models, populate
from scenemotion.pipeline.outputs import MOTION_KEYS
from scenemotion.render.glb import decode_body_animation, read_glb

ROOM = Path(__file__).resolve().parents[1] / "data" / "scenes" / "apartment_0.ply"
ACTIONS = ("sit", "lie", "stand")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, tiny_corpus) -> Path:
    """Shipped anchor + mapper checkpoints and a tiny completion model trained on a tiny corpus."""
    root = tmp_path_factory.mktemp("populate_models")
    shipped = resolve_checkpoint_dir("data/checkpoints")
    for name in ("anchor_pose_cvae", "anchor_place_refiner", "neural_mapper"):
        for ext in (".pt", ".json"):
            shutil.copy(shipped / f"{name}{ext}", root / f"{name}{ext}")
    corpus_dir, cache = tiny_corpus
    clips = build_clips(load_corpus(corpus_dir), corpus_dir, stride=15, cache_root=cache)
    torch.manual_seed(0)
    model, metrics = train_model(clips, CompletionTrainConfig(steps=40, batch=16, width=32, ff=64, layers=1,
                                                              heads=2, latent=8, warmup_steps=5))
    save_completion(model, root, {"test": True, "metrics": metrics["final"]})
    return root


@pytest.fixture(scope="module")
def config(checkpoints):
    return DEFAULT_POPULATE.with_checkpoints(str(checkpoints))


@pytest.fixture(scope="module")
def models(config):
    return load_pipeline_models(config)


@pytest.fixture(scope="module")
def run(tmp_path_factory, config, models):
    out = tmp_path_factory.mktemp("populate_out")
    cache = tmp_path_factory.mktemp("populate_cache")
    result = populate(ROOM, ACTIONS, 2, 7, config, out=out, cache_root=str(cache), models=models)
    return result, out, cache


def _npz(folder: Path) -> dict:
    with np.load(folder / "motion.npz") as z:
        return {k: z[k] for k in z.files}


def test_outputs_follow_the_design_layout_with_consistent_frame_counts(run, models) -> None:
    result, out, _ = run
    seq = out / "apartment_0" / "sit-lie-stand_seed7"
    assert sorted(p.name for p in seq.iterdir()) == ["report.json", "sample_0", "sample_1"]
    for k in (0, 1):
        folder = seq / f"sample_{k}"
        assert sorted(p.name for p in folder.iterdir()) == ["motion.bvh", "motion.glb", "motion.npz", "preview.png"]
        z = _npz(folder)
        assert set(MOTION_KEYS) <= set(z)
        t = len(z["transl"])
        assert t > 2 * DEFAULT_POPULATE.completion.frames
        assert z["global_orient"].shape == (t, 6) and z["pose"].shape == (t, models.body.pose_dim)
        assert z["joints"].shape == (t, len(z["joint_names"]), 3)
        assert z["frame_actions"].shape == (t,)
        assert list(z["actions"]) == list(ACTIONS) and z["anchor_frames"].shape == (3,)
        assert np.all(np.diff(z["anchor_frames"]) > 0) and z["anchor_frames"][-1] < t
        assert float(z["fps"]) == 30.0 and str(z["body_model"]) == "anny/lowres"
        assert z["path"].shape[1] == 3 and len(z["path"]) > 10
        glb = read_glb(folder / "motion.glb")
        times, verts = decode_body_animation(glb)
        assert len(times) == t and verts.shape[1] == models.body.num_vertices
    table = ds.dataset(out / "frames", format="parquet", partitioning="hive").to_table()
    assert table.num_rows == sum(len(_npz(seq / f"sample_{k}")["transl"]) for k in (0, 1))
    report = json.loads((out / "report.json").read_text())
    scene = report["scenes"]["apartment_0"]
    assert scene["status"] == "ok" and scene["error"] is None and len(scene["samples"]) == 2
    for s in scene["samples"]:
        assert {"metrics", "timings_s", "seed", "digests"} <= set(s)
        assert set(s["digests"]["checkpoints"]) == {"anchor_pose_cvae", "anchor_place_refiner", "neural_mapper",
                                                    "completion"}


def test_anchor_frames_put_the_body_at_its_anchors(run) -> None:
    result, out, _ = run
    for r in result.samples:
        z = _npz(r.folder)
        f = z["anchor_frames"]
        np.testing.assert_allclose(z["transl"][f], r.anchors.transl[0], atol=2e-3)
        rot = lambda x: sixd_to_rotmat(torch.as_tensor(x, dtype=torch.float32)).numpy()  # noqa: E731
        np.testing.assert_allclose(rot(z["global_orient"][f]), rot(r.anchors.global_orient[0]), atol=2e-3)
        assert list(z["frame_actions"][f]) == list(ACTIONS)


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_the_same_seed_reproduces_every_file_byte_for_byte(run, config, models, tmp_path) -> None:
    _, out, cache = run
    populate(ROOM, ACTIONS, 2, 7, config, out=tmp_path, cache_root=str(cache), models=models)
    rel = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file() and p.name != "report.json")
    assert len(rel) == 10  # 2 × (npz, png, glb, bvh) + the frames table + the scene's room.glb
    for p in rel:
        assert (out / p).read_bytes() == (tmp_path / p).read_bytes(), p


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_another_seed_gives_other_people(run, config, models, tmp_path) -> None:
    result, _, cache = run
    other = populate(ROOM, ACTIONS, 1, 8, config, cache_root=str(cache), models=models)
    assert not np.allclose(other.samples[0].final.transl[:50], result.samples[0].final.transl[:50])


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_failed_stage_leaves_no_partial_sample_and_keeps_old_outputs(run, config, models, monkeypatch,
                                                                       tmp_path) -> None:
    _, first_out, cache = run
    out = shutil.copytree(first_out, tmp_path / "out")  # this test's own outputs: the failure is recorded in them
    folder = out / "apartment_0" / "sit-lie-stand_seed7" / "sample_0"
    before = (folder / "motion.npz").read_bytes()

    def broken_glb(path, *args, **kwargs):
        Path(path).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr("scenemotion.render.skinned.write_skinned_glb", broken_glb)
    with pytest.raises(OSError, match="disk full"):
        populate(ROOM, ACTIONS, 1, 7, config, out=out, cache_root=str(cache), models=models)
    assert (folder / "motion.npz").read_bytes() == before
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # no staging folders left
    report = json.loads((folder.parent / "report.json").read_text())
    assert report["status"] == "failed" and "disk full" in report["error"]  # the rerun failed, and says so
    # ... and still lists the earlier run's samples, whose folders and frame rows are kept: they agree
    assert report["samples_from_earlier_run"] is True
    _assert_report_frames_and_folders_agree(out, "apartment_0", "sit-lie-stand_seed7", {0, 1})


def _assert_report_frames_and_folders_agree(out: Path, scene_id: str, sequence_id: str, expected: set) -> None:
    seq = out / scene_id / sequence_id
    listed = {s["sample"] for s in json.loads((seq / "report.json").read_text())["samples"]}
    merged = {s["sample"] for s in json.loads((out / "report.json").read_text())["scenes"][scene_id]["samples"]
              if s["sequence_id"] == sequence_id}
    folders = {int(p.name.split("_")[1]) for p in seq.glob("sample_*")}
    rows = set(ds.dataset(out / "frames" / f"scene={scene_id}" / f"{sequence_id}.parquet", format="parquet")
               .to_table(columns=["sample"]).column("sample").to_pylist())
    assert listed == merged == folders == rows == expected


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_rerun_with_fewer_samples_replaces_the_sequence_whole_and_clears_killed_staging(run, config, models,
                                                                                          tmp_path) -> None:
    import os
    _, first_out, cache = run
    out = shutil.copytree(first_out, tmp_path / "out")
    seq = out / "apartment_0" / "sit-lie-stand_seed7"
    # what a SIGKILL during the write phase leaves: a staging sample folder and a temporary report, both old
    dead = seq / ".sample_0.tmp-deadbeef"
    dead.mkdir()
    (dead / "motion.npz").write_bytes(b"half")
    tmp_report = seq / ".report.json.tmp-0123456789ab"
    tmp_report.write_text("{")
    for p in (dead / "motion.npz", dead, tmp_report):
        os.utime(p, (1e9, 1e9))
    populate(ROOM, ACTIONS, 1, 7, config.replace(glb=False, preview=False), out=out, cache_root=str(cache),
             models=models)
    assert not dead.exists() and not tmp_report.exists()
    assert not [p for p in seq.iterdir() if p.name.startswith(".")]
    _assert_report_frames_and_folders_agree(out, "apartment_0", "sit-lie-stand_seed7", {0})


def test_another_scene_with_the_same_id_never_replaces_the_first(run, config, models, tmp_path) -> None:
    from scenemotion.errors import ConfigError
    _, first_out, _ = run
    out = shutil.copytree(first_out, tmp_path / "out")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    other = tmp_path / "elsewhere" / "apartment_0.ply"  # another file whose name gives the same scene id
    other.parent.mkdir()
    shutil.copy(ROOM, other)
    with pytest.raises(ConfigError, match=r"already holds the outputs of .*apartment_0\.ply.*same scene id"):
        populate(other, ACTIONS, 1, 7, config, out=out, models=models)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_bad_input_is_reported_as_failed_with_the_error(config, models, tmp_path) -> None:
    with pytest.raises(UnknownActionError, match="fly"):
        populate(ROOM, ("sit", "fly"), 1, 0, config, out=tmp_path, models=models)
    report = json.loads((tmp_path / "report.json").read_text())
    scene = report["scenes"]["apartment_0"]
    assert scene["status"] == "failed" and "fly" in scene["error"]
    assert not list(tmp_path.glob("apartment_0/*/sample_*"))


# --- the shipped checkpoints (what `make demo` runs): the motion itself ----------------------------------

@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    out = tmp_path_factory.mktemp("populate_shipped")
    return populate(ROOM, ACTIONS, 2, 0, DEFAULT_POPULATE.replace(glb=False, preview=False), out=out,
                    cache_root=str(tmp_path_factory.mktemp("populate_shipped_cache")))


def test_no_joint_jumps_more_than_20_cm_between_frames(shipped) -> None:
    z = _npz(shipped.samples[0].folder)
    assert np.linalg.norm(np.diff(z["joints"], axis=0), axis=-1).max() < 0.2
    np.testing.assert_allclose(z["transl"][z["anchor_frames"]], shipped.samples[0].anchors.transl[0], atol=2e-3)


def test_no_vertex_moves_more_than_10_cm_between_frames_and_labels_follow_the_retimed_frames(shipped) -> None:
    for sample in shipped.samples:
        z = _npz(sample.folder)
        v = sample.vertices
        assert np.linalg.norm(np.diff(v, axis=0), axis=-1).max() <= DEFAULT_POPULATE.optim.retime_max_move_m + 1e-3
        assert len(z["frame_actions"]) == len(z["transl"]) == len(v) == sample.completed.n_frames
        np.testing.assert_array_equal(z["frame_actions"][z["anchor_frames"]], list(sample.anchors.actions))


def test_no_root_spins_faster_than_a_person_turns(shipped) -> None:
    """Lying down and getting up included: the completed and the final root turn at most
    `MAX_ROOT_TURN_DEG` a frame (the heading of a body on its side is ill-defined; split and smoothed apart,
    the root spun 140° in three frames)."""
    for sample in shipped.samples:
        for orient in (sample.completed.global_orient, _npz(sample.folder)["global_orient"]):
            assert np.degrees(turn_angles(np.asarray(orient, np.float64))).max() <= MAX_ROOT_TURN_DEG + 0.5


def test_optimisation_lowers_penetration_and_foot_skating(shipped) -> None:
    walked = 0
    for sample in shipped.samples:
        m = sample.metrics
        before = m["before_optimisation"]
        assert m["penetration_mean_m"] < before["penetration_mean_m"]
        assert m["non_collision"] >= before["non_collision"]
        if m["stance_skate_mps"] is None:  # no steady walking long enough to measure a gait (a short walk)
            continue
        walked += 1
        # the planted gait's own stance phases (gait events, not a speed threshold): the mid-stance ankle is still
        assert m["stance_skate_mps"] <= 0.05
        if before["stance_skate_mps"] is not None:
            assert m["stance_skate_mps"] < before["stance_skate_mps"]
    assert walked >= 1, "no sample of the demo walks steadily enough to measure its stance"


def test_pieces_join_without_visible_seams(shipped) -> None:
    """At the joins of completed pieces the pelvis and joints accelerate no more than inside pieces."""
    c = shipped.samples[0].completed
    seams = c.seam_frames
    assert len(seams) >= 1
    joints = posed_body(load_body("anny", "lowres"), c.pose, c.global_orient, c.transl)[0].astype(float)
    for x in (c.transl.astype(float)[:, None], joints):
        acc = np.linalg.norm(np.diff(x, 2, axis=0), axis=-1).max(1)  # acc[i] is centred on frame i + 1
        inner = np.ones(len(acc), bool)
        for f in seams:
            inner[max(0, f - 4):f + 3] = False
        assert acc[seams - 1].max() <= np.percentile(acc[inner], 95)


def test_cli_populates_and_reports_bad_input_in_one_line(checkpoints, tmp_path) -> None:
    from typer.testing import CliRunner

    from scenemotion.cli import app

    common = ["--checkpoints", str(checkpoints), "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out")]
    ok = CliRunner().invoke(app, ["populate", str(ROOM), "--actions", "sit,stand", "--samples", "1", "--seed", "3",
                                  "--no-optimize", "--export-vertices", "--no-glb", *common])
    assert ok.exit_code == 0, ok.output
    z = _npz(tmp_path / "out" / "apartment_0" / "sit-stand_seed3" / "sample_0")
    assert z["vertices"].shape == (len(z["transl"]), 1229, 3) and z["faces"].shape[1] == 3
    assert not (tmp_path / "out" / "apartment_0" / "sit-stand_seed3" / "sample_0" / "motion.glb").exists()
    bad = CliRunner().invoke(app, ["populate", str(ROOM), "--actions", "sit,fly", *common])
    assert bad.exit_code == 2 and "fly" in bad.output and "Traceback" not in bad.output


@pytest.mark.slow  # 20-35 s: `make test-slow` (CI) runs it
def test_one_sample_that_cannot_be_made_does_not_discard_the_others(config, models, monkeypatch, tmp_path) -> None:
    from scenemotion.errors import NoPlacementError
    from scenemotion.ids import derive_seed, sample_seed, stage_seed

    real = __import__("scenemotion.pipeline.stages", fromlist=["sample_anchors"]).sample_anchors
    base = stage_seed(sample_seed(3, 1), "anchors")  # sample 1 of seed 3, every one of its draws
    doomed = {base, *(derive_seed(base, "retry", t) for t in range(1, 10))}

    def sample_anchors(scene, actions, n, seed, *args, **kwargs):
        if seed in doomed:
            raise NoPlacementError("sit", "apartment_0", "no reachable place (this test's)")
        return real(scene, actions, n, seed, *args, **kwargs)

    monkeypatch.setattr("scenemotion.pipeline.stages.sample_anchors", sample_anchors)
    result = populate(ROOM, ACTIONS, 3, 3, config, out=tmp_path, models=models)
    assert [s.index for s in result.samples] == [0, 2] and list(result.failures) == [1]
    seq = tmp_path / "apartment_0" / "sit-lie-stand_seed3"
    assert (seq / "sample_0" / "motion.npz").is_file() and (seq / "sample_2" / "motion.npz").is_file()
    assert not (seq / "sample_1").exists()
    report = json.loads((seq / "report.json").read_text())
    assert report["status"] == "partial" and [s["sample"] for s in report["samples"]] == [0, 2]
    (failed,) = report["failed_samples"]
    assert failed["sample"] == 1 and failed["stage"] == "anchors" and "reachable" in failed["error"]
    top = json.loads((tmp_path / "report.json").read_text())
    assert top["scenes"]["apartment_0"]["status"] == "partial"


@pytest.mark.slow  # 20-35 s: `make test-slow` (CI) runs it
def test_a_pose_that_fits_no_place_is_drawn_again(config, models, monkeypatch, tmp_path) -> None:
    """Stage 1 redraws a sample whose drawn pose fits no candidate place (another pose may), but not one whose
    room has no place at all: that error comes at once."""
    from scenemotion.errors import NoPlacementError
    from scenemotion.ids import sample_seed, stage_seed

    real = __import__("scenemotion.pipeline.stages", fromlist=["sample_anchors"]).sample_anchors
    first = stage_seed(sample_seed(4, 0), "anchors")
    calls = []

    def sample_anchors(scene, actions, n, seed, *args, **kwargs):
        calls.append(seed)
        if seed == first:
            raise NoPlacementError("lie", "apartment_0", "every candidate penetrates (this test's)", pose_dependent=True)
        return real(scene, actions, n, seed, *args, **kwargs)

    monkeypatch.setattr("scenemotion.pipeline.stages.sample_anchors", sample_anchors)
    result = populate(ROOM, ACTIONS, 1, 4, config, out=tmp_path / "redrawn", models=models)
    assert [s.index for s in result.samples] == [0] and len(calls) == 2 and calls[0] == first != calls[1]

    def no_room(scene, actions, n, seed, *args, **kwargs):
        calls.append(seed)
        raise NoPlacementError("lie", "apartment_0", "no bed or sofa (this test's)")

    calls.clear()
    monkeypatch.setattr("scenemotion.pipeline.stages.sample_anchors", no_room)
    with pytest.raises(NoPlacementError, match="no bed or sofa"):
        populate(ROOM, ACTIONS, 1, 4, config, out=tmp_path / "none", models=models)
    assert len(calls) == 1
