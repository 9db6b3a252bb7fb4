"""`scenemotion.datasets.load` (issue 17, item 8): fixed-length windows over a real populate output and a
dataset version, equal to the motion.npz slices, filtered by the report's metrics, split by scene."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from populated import CONFIG, ROOM, Populated, populated

import scenemotion
from scenemotion.datasets import load, scene_split
from scenemotion.datasets.training import DatasetFolderError
from scenemotion.io.frame_table import frame_arrays
from scenemotion.io.tensors import tensor_array, write_parquet
from scenemotion.pipeline.dataset import write_manifest

W, STRIDE = 48, 20


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Populated:
    return populated(tmp_path_factory)


def _frames_file(run: Populated, out: Path | None = None) -> Path:
    return (out or run.out) / "frames" / f"scene={run.scene_id}" / f"{run.sequence_id}.parquet"


def _assert_windows_match_npz(data, run: Populated) -> None:
    for i in range(len(data)):
        item = data[i]
        z, a = run.npz(item["sample"]), item["start"]
        for key in ("pose", "transl", "global_orient", "joints"):
            np.testing.assert_array_equal(item[key].numpy(), z[key][a:a + data.window])
        assert [data.labels[j] for j in item["labels"]] == list(z["frame_actions"][a:a + data.window])


def test_windows_equal_the_motion_npz_slices(run) -> None:
    data = load(run.out, window=W, stride=STRIDE)
    lengths = {s["sample"]: s["metrics"]["frames"] for s in run.report_samples()}
    assert len(data) == sum((t - W) // STRIDE + 1 for t in lengths.values()) > 4
    item = data[len(data) - 1]
    assert item["pose"].shape == (W, 222) and item["transl"].shape == (W, 3)
    assert item["global_orient"].shape == (W, 6) and item["joints"].shape == (W, 38, 3)
    assert item["labels"].dtype == torch.int64 and item["pose"].dtype == torch.float32
    assert (item["scene_id"], item["sequence_id"]) == (run.scene_id, run.sequence_id)
    assert item["start"] == (lengths[item["sample"]] - W) // STRIDE * STRIDE  # the last window that fits
    _assert_windows_match_npz(data, run)
    metrics = {s["sample"]: s["metrics"] for s in run.report_samples()}
    assert item["metrics"]["non_collision"] == metrics[item["sample"]]["non_collision"]
    assert {"walk", "sit", "stand"} <= set(data.labels) and data.labels[:3] == ("walk", "stand", "sit")
    assert data.conventions["units"] == "metre" and data.joint_names[0] == "root" and data.fps == 30.0


def test_min_non_collision_drops_the_sample_below_the_threshold(run) -> None:
    scores = {s["sample"]: s["metrics"]["non_collision"] for s in run.report_samples()}
    low, high = min(scores.values()), max(scores.values())
    assert low < high, "the two samples must differ for the filter to be tested"
    threshold = (low + high) / 2
    data = load(run.out, window=W, stride=STRIDE, min_non_collision=threshold)
    kept = {s.sample for s in data.samples}
    assert kept == {k for k, v in scores.items() if v >= threshold} and len(kept) == 1
    assert {data[i]["sample"] for i in range(len(data))} == kept and len(data) > 0
    assert len(load(run.out, W, STRIDE, where=lambda m: m["frames"] > 10 ** 6)) == 0


def test_a_failed_rerun_leaves_its_sequence_out(run, tmp_path, monkeypatch) -> None:
    out = shutil.copytree(run.out, tmp_path / "out")

    def broken(path, arrays):
        raise OSError("disk full")

    monkeypatch.setattr("scenemotion.pipeline.outputs.write_npz", broken)
    with pytest.raises(OSError, match="disk full"):
        scenemotion.populate(ROOM, ("sit", "stand"), 2, 3, CONFIG, out=out, cache_root=str(run.cache))
    report = json.loads((out / run.scene_id / run.sequence_id / "report.json").read_text())
    assert report["status"] == "failed" and report["samples_from_earlier_run"] is True
    assert _frames_file(run, out).exists()  # the earlier rows are still on disk ...
    assert len(load(out, W, STRIDE)) == 0  # ... but a failed sequence is not training data


def test_the_split_is_by_scene_and_stable_when_scenes_are_added() -> None:
    first = [f"room_{i:04d}" for i in range(300)]
    splits = {s: scene_split(s, 0.2, seed=5) for s in first}
    more = [f"house_{i}" for i in range(300)] + first[::-1]  # other scenes, and the first ones in another order
    assert all(scene_split(s, 0.2, seed=5) == splits[s] for s in more if s in splits)
    share = np.mean([scene_split(s, 0.2, seed=5) == "val" for s in first + more[:300]])
    assert 0.15 < share < 0.25
    assert {s for s in first if scene_split(s, 0.2, seed=6) != splits[s]}  # the seed draws another split
    assert {scene_split(s, 0.0) for s in first} == {"train"} and {scene_split(s, 1.0) for s in first} == {"val"}


def test_train_and_val_of_a_real_output_never_share_a_scene(run) -> None:
    split = scene_split(run.scene_id, 0.5, seed=0)
    train, val = (load(run.out, W, STRIDE, split=s, val_fraction=0.5, seed=0) for s in ("train", "val"))
    assert set(train.scenes).isdisjoint(val.scenes)
    assert set(train.scenes) | set(val.scenes) == {run.scene_id}
    assert len({"train": train, "val": val}[split]) == len(load(run.out, W, STRIDE))


def test_a_dataloader_batch_collates(run) -> None:
    data = load(run.out, window=W, stride=STRIDE)
    batch = next(iter(torch.utils.data.DataLoader(data, batch_size=4, shuffle=True,
                                                  generator=torch.Generator().manual_seed(0))))
    assert batch["pose"].shape == (4, W, 222) and batch["joints"].shape == (4, W, 38, 3)
    assert batch["labels"].shape == (4, W) and batch["labels"].max() < len(data.labels)
    assert batch["scene_id"] == [run.scene_id] * 4 and batch["sample"].shape == (4,)
    assert batch["metrics"]["non_collision"].shape == (4,) and not torch.isnan(batch["metrics"]["non_collision"]).any()


def test_a_dataset_version_reads_the_files_of_its_manifest(run, tmp_path) -> None:
    version = shutil.copytree(run.out, tmp_path / "datasets" / "demo" / "v-test")
    write_manifest(version, "demo", "v-test", {"test": True})
    direct = load(run.out, W, STRIDE)
    for folder in (version, version.parent):  # the version, and its name folder through LATEST
        data = load(folder, W, STRIDE)
        assert len(data) == len(direct)
        np.testing.assert_array_equal(data[3]["joints"], direct[3]["joints"])
    table = pq.read_table(_frames_file(run, version))
    pq.write_table(table.slice(0, 10), _frames_file(run, version))  # the file changed after the manifest
    with pytest.raises(DatasetFolderError, match="changed since the manifest"):
        load(version, W, STRIDE)


def test_a_folder_that_is_no_output_is_named_with_the_fix(tmp_path) -> None:
    with pytest.raises(DatasetFolderError, match=rf"{tmp_path}: not a scenemotion output .*populate --out"):
        load(tmp_path)
    with pytest.raises(DatasetFolderError, match="no such folder"):
        load(tmp_path / "missing")


def test_frame_tables_of_the_older_tensor_format_still_load(run, tmp_path) -> None:
    out = shutil.copytree(run.out, tmp_path / "out")
    path = _frames_file(run, out)
    table = pq.read_table(path)
    arrays = frame_arrays(table)
    old = pa.table({"sequence_id": table.column("sequence_id"), "sample": table.column("sample"),
                    "frame": table.column("frame"), "action": table.column("action"),
                    **{k: tensor_array(v) for k, v in arrays.items()}})
    old_meta = {k: v for k, v in table.schema.metadata.items() if k not in (b"format", b"conventions")}
    write_parquet(old.replace_schema_metadata(old_meta), str(path))  # as frame_table wrote before format 2
    assert isinstance(pq.read_schema(path).field("joints").type, pa.FixedShapeTensorType)
    data = load(out, W, STRIDE)
    assert len(data) == len(load(run.out, W, STRIDE))
    _assert_windows_match_npz(data, run)


@pytest.mark.slow
def test_adding_a_real_scene_moves_no_other_between_train_and_val(run, tmp_path) -> None:
    out = shutil.copytree(run.out, tmp_path / "out")
    before = {seed: load(out, W, STRIDE, split="val", val_fraction=0.5, seed=seed).scenes for seed in range(8)}
    living = ROOM.with_name("living_0.ply")
    scenemotion.populate(living, ("sit", "stand"), 1, 4, CONFIG, out=out, cache_root=str(run.cache))
    for seed in range(8):
        train, val = (load(out, W, STRIDE, split=s, val_fraction=0.5, seed=seed) for s in ("train", "val"))
        assert set(train.scenes).isdisjoint(val.scenes) and set(train.scenes) | set(val.scenes) == {"bedroom_0",
                                                                                                    "living_0"}
        assert (run.scene_id in val.scenes) == (run.scene_id in before[seed])
