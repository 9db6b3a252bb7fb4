"""The orchestration's library side without Prefect: stage keys, the stage store, scene collections, overrides."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from scenemotion.completion.inference import CompletedMotion
from scenemotion.config import DEFAULT_POPULATE, with_overrides
from scenemotion.errors import CacheCorruptError, ConfigError
from scenemotion.ids import STAGES, stage_keys
from scenemotion.io.fetch import local_copy
from scenemotion.pipeline.collection import discover_scenes
from scenemotion.pipeline.request import RoomJob, SequenceJob
from scenemotion.pipeline.store import MemoryStore, StageStore
from scenemotion.planning.plan import PlannedPath

DIGESTS = {"anchor_pose_cvae": "a" * 64, "anchor_place_refiner": "b" * 64, "neural_mapper": "c" * 64,
           "completion": "d" * 64}


def _job(scene_sha256: str = "f" * 64, **changes) -> SequenceJob:
    room = RoomJob(scene="room.ply", scene_id="room", sequences=(("sit", "stand"),), seed=0, samples=2,
                   config=DEFAULT_POPULATE, store="s", cache="c", out="out", scratch="x", checkpoints=DIGESTS,
                   scene_sha256=scene_sha256)
    return dataclasses.replace(room, **changes).sequence(("sit", "stand"))


def _changed(a: dict, b: dict) -> list[str]:
    return [s for s in STAGES if a[s] != b[s]]


def test_a_changed_checkpoint_changes_its_stage_key_and_every_key_downstream_only() -> None:
    keys = stage_keys(_job())
    assert len(set(keys.values())) == len(STAGES)
    for model, first in [("neural_mapper", "planning"), ("completion", "completion"),
                         ("anchor_place_refiner", "anchors"), ("anchor_pose_cvae", "anchors")]:
        other = stage_keys(_job(checkpoints={**DIGESTS, model: "e" * 64}))
        assert _changed(keys, other) == list(STAGES[STAGES.index(first):]), model
    assert _changed(keys, stage_keys(_job("0" * 64))) == list(STAGES)
    optim = DEFAULT_POPULATE.replace(optim=DEFAULT_POPULATE.optim.replace(iterations=5))
    assert _changed(keys, stage_keys(_job(config=optim))) == ["optimisation", "export"]
    assert _changed(keys, stage_keys(_job(out="elsewhere"))) == ["export"]
    # where the checkpoints live is not what they are: their sha256s are
    moved = DEFAULT_POPULATE.with_checkpoints("/somewhere/else")
    assert stage_keys(_job(config=moved)) == keys
    assert _job().keys == keys  # the job's own keys are the same chain


def test_a_room_job_merges_the_scenes_up_axis_into_its_config_once() -> None:
    room = RoomJob.build("room.ply", "room", [["sit"]], 1, 0, DEFAULT_POPULATE, DIGESTS, up="y", out="o")
    assert room.config.preprocess.up == "y" and DEFAULT_POPULATE.preprocess.up == "z"
    assert room.out == "o" and room.store is None and room.cache is None
    assert [j.sequence_id for j in room.jobs()] == ["sit_seed0"]
    assert RoomJob.build("room.ply", "room", [["sit"]], 1, 0, DEFAULT_POPULATE, DIGESTS).config is DEFAULT_POPULATE


def test_stage_results_round_trip_exactly_through_the_store(tmp_path) -> None:
    rng = np.random.default_rng(0)
    path = PlannedPath(xy=rng.normal(size=(7, 2)), z=np.zeros(7, np.float32), yaw=rng.normal(size=7),
                       connector=np.array([1, 0, 0, 0, 0, 0, 1], bool), cells=np.arange(8).reshape(4, 2),
                       cost=3.25, method="neural", seed=11)
    motion = CompletedMotion(transl=rng.normal(size=(5, 3)).astype(np.float32), global_orient=np.ones((5, 6)),
                             pose=rng.normal(size=(5, 4)), frame_actions=np.array(["walk"] * 5),
                             anchor_frames=np.array([0, 4]), seam_frames=np.array([], np.int64), pieces=1, fps=30.0)
    store = StageStore(f"file://{tmp_path}")
    uri = store.put("planning", "k1", [[path, path], [path]], {"seconds": [0.5, 0.25]})
    assert uri.startswith("file://") and store.exists("planning", "k1")
    value, meta = store.get("planning", "k1")
    assert meta["seconds"] == [0.5, 0.25] and len(value) == 2 and len(value[0]) == 2
    got = value[1][0]
    for f in dataclasses.fields(PlannedPath):
        a, b = getattr(path, f.name), getattr(got, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        elif isinstance(a, float) and np.isnan(a):
            assert np.isnan(b)
        else:
            assert a == b
    store.put("completion", "k2", [motion])
    back = store.get("completion", "k2")[0][0]
    assert back.frame_actions.tolist() == ["walk"] * 5 and back.pieces == 1 and np.array_equal(back.pose, motion.pose)
    first = (tmp_path / "stages" / "completion" / "k2.npz").read_bytes()
    store.put("completion", "k2", [motion])
    assert (tmp_path / "stages" / "completion" / "k2.npz").read_bytes() == first  # deterministic bytes
    (tmp_path / "stages" / "completion" / "k2.npz").write_bytes(first[: len(first) // 2])
    with pytest.raises(CacheCorruptError, match="k2.npz"):
        store.get("completion", "k2")
    with pytest.raises(CacheCorruptError, match="missing"):
        store.get("anchors", "nothing")
    assert not list((tmp_path / "stages").rglob("*.tmp-*"))


def test_the_memory_store_keeps_objects_and_names_a_result_never_computed() -> None:
    store = MemoryStore()
    value = [np.arange(3)]
    store.put("anchors", "k", value, {"seconds": [1.0]})
    got, meta = store.get("anchors", "k")
    assert got is value and meta == {"stage": "anchors", "key": "k", "seconds": [1.0]}
    assert store.exists("anchors", "k") and not store.exists("planning", "k")
    with pytest.raises(CacheCorruptError, match="planning/k"):
        store.get("planning", "k")


def _mesh(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("ply\n")
    return path


def test_collections_from_prox_and_matterport_folders_globs_and_manifests(tmp_path) -> None:
    prox = tmp_path / "prox"
    for name in ("MPH1Library", "N3OpenArea"):
        _mesh(prox / "scenes" / f"{name}.ply")
    (prox / "scenes" / "MPH1Library.labels.json").write_text("{}")
    found = discover_scenes([prox])
    assert [e.scene_id for e in found] == ["MPH1Library", "N3OpenArea"]

    mp = tmp_path / "mp"
    for house in ("17DRP5sb8fy", "1LXtFkjw3qL"):
        _mesh(mp / house / "region_segmentations" / "region0.ply")
        _mesh(mp / house / "object_segmentations" / "chair.ply")
    ids = [e.scene_id for e in discover_scenes([mp])]
    assert ids == ["17DRP5sb8fy-region0", "1LXtFkjw3qL-region0"]  # stems clash: the house tells them apart

    globbed = discover_scenes([str(prox / "scenes" / "N3*.ply")])
    assert [e.scene_id for e in globbed] == ["N3OpenArea"]

    (tmp_path / "list.txt").write_text("# two rooms\nprox/scenes/N3OpenArea.ply\n\nmp/17DRP5sb8fy\n")
    assert [e.scene_id for e in discover_scenes([tmp_path / "list.txt"])] == ["N3OpenArea", "region0"]
    (tmp_path / "c.json").write_text(json.dumps({"scenes": [{"path": "prox/scenes/MPH1Library.ply", "id": "library",
                                                            "up": "y"}]}))
    (entry,) = discover_scenes([tmp_path / "c.json"])
    assert (entry.scene_id, entry.up) == ("library", "y")
    assert len(discover_scenes([prox, prox / "scenes" / "N3OpenArea.ply"])) == 2  # each scene once

    for bad, match in [(tmp_path / "nope", "does not exist"), (str(tmp_path / "*.obj"), "matches no mesh"),
                       (tmp_path / "list.txt.bak", "does not exist")]:
        with pytest.raises(ConfigError, match=match):
            discover_scenes([bad])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="holds no mesh"):
        discover_scenes([tmp_path / "empty"])


def test_config_overrides_replace_nested_fields_and_name_unknown_ones() -> None:
    cfg = with_overrides(DEFAULT_POPULATE, {"optim": {"iterations": 7}, "glb": False})
    assert cfg.optim.iterations == 7 and cfg.glb is False and cfg.optim.lr == DEFAULT_POPULATE.optim.lr
    assert cfg.digest() != DEFAULT_POPULATE.digest()
    with pytest.raises(ConfigError, match=r"config\.optim\.iterationz"):
        with_overrides(DEFAULT_POPULATE, {"optim": {"iterationz": 7}})
    with pytest.raises(ConfigError, match="mapping"):
        with_overrides(DEFAULT_POPULATE, {"optim": 3})


def test_a_remote_scene_is_fetched_with_its_sidecar_and_again_when_it_changes(tmp_path) -> None:
    import fsspec

    fs = fsspec.filesystem("memory")
    fs.pipe_file("/bucket/room.ply", b"ply one")
    fs.pipe_file("/bucket/room.labels.json", b"{}")
    first = local_copy("memory://bucket/room.ply", tmp_path)
    assert first.read_bytes() == b"ply one" and first.with_name("room.labels.json").read_bytes() == b"{}"
    assert local_copy("memory://bucket/room.ply", tmp_path) == first  # fetched once
    fs.pipe_file("/bucket/room.ply", b"ply two, longer")
    second = local_copy("memory://bucket/room.ply", tmp_path)
    assert second != first and second.read_bytes() == b"ply two, longer"
    assert not [p for p in (tmp_path / "inputs").iterdir() if p.name.startswith(".")]
    assert local_copy(tmp_path / "here.ply", tmp_path) == tmp_path / "here.ply"  # local paths are used in place
    with pytest.raises(FileNotFoundError, match="memory://bucket/none.ply"):
        local_copy("memory://bucket/none.ply", tmp_path)
