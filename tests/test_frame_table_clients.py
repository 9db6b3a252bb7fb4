"""The frame table as its users' tools read it (issue 17, item 6): pyarrow's hive dataset, duckdb's
`read_parquet`, pandas and Hugging Face `datasets` all get every frame with its shape, and the schema
metadata says how to read it. Runs the README's duckdb query and pandas snippet on a real populate output."""

from __future__ import annotations

import json

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest
from populated import Populated, populated

from scenemotion.io.frame_table import frame_arrays, read_metadata, write_frames

#: README "Outputs of populate": pelvis speed per sample (transl is the pelvis; fps a column of every row)
README_SPEED_SQL = """
SELECT scene, sequence_id, sample, avg(list_distance(transl, prev)) * any_value(fps) AS pelvis_speed_mps
FROM (SELECT *, lag(transl) OVER (PARTITION BY scene, sequence_id, sample ORDER BY frame) AS prev
      FROM read_parquet('{out}/frames/**/*.parquet', hive_partitioning = true))
WHERE prev IS NOT NULL GROUP BY ALL ORDER BY ALL
"""
#: README: the typed view (fixed-size arrays of the Anny body's 38 joints)
README_VIEW_SQL = """
CREATE VIEW frames AS SELECT * REPLACE (transl::FLOAT[3] AS transl, global_orient::FLOAT[6] AS global_orient,
                                        pose::FLOAT[6][37] AS pose, joints::FLOAT[3][38] AS joints)
FROM read_parquet('{out}/frames/**/*.parquet', hive_partitioning = true)
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Populated:
    return populated(tmp_path_factory)


def _frames_file(run: Populated):
    return run.out / "frames" / f"scene={run.scene_id}" / f"{run.sequence_id}.parquet"


def test_the_hive_dataset_reads_every_frame_as_typed_fixed_size_lists(run) -> None:
    table = ds.dataset(run.out / "frames", format="parquet", partitioning="hive").to_table()
    f32 = pa.float32()
    assert table.schema.field("transl").type == pa.list_(f32, 3)
    assert table.schema.field("global_orient").type == pa.list_(f32, 6)
    assert table.schema.field("pose").type == pa.list_(pa.list_(f32, 6), 37)
    assert table.schema.field("joints").type == pa.list_(pa.list_(f32, 3), 38)
    assert set(table.column("scene").to_pylist()) == set(table.column("scene_id").to_pylist()) == {run.scene_id}
    arrays = frame_arrays(table.sort_by([("sample", "ascending"), ("frame", "ascending")]))
    z = [run.npz(k) for k in (0, 1)]
    for key in ("transl", "global_orient", "pose", "joints"):
        np.testing.assert_array_equal(arrays[key], np.concatenate([s[key] for s in z]))


def test_duckdb_pelvis_speed_per_sample_equals_numpy_over_motion_npz(run) -> None:
    rows = duckdb.sql(README_SPEED_SQL.format(out=run.out)).fetchall()
    assert [(r[0], r[1], r[2]) for r in rows] == [(run.scene_id, run.sequence_id, k) for k in (0, 1)]
    for (_, _, k, speed) in rows:
        z = run.npz(k)
        expected = np.linalg.norm(np.diff(z["transl"].astype(np.float64), axis=0), axis=1).mean() * float(z["fps"])
        assert speed == pytest.approx(expected, rel=1e-6)
        assert speed > 0.05  # people move: a constant or zero column would not pass


def test_duckdb_view_gives_fixed_size_arrays_with_the_pelvis_as_joint_one(run) -> None:
    con = duckdb.connect()
    con.sql(README_VIEW_SQL.format(out=run.out))
    rel = con.sql("SELECT * FROM frames")
    types = dict(zip(rel.columns, map(str, rel.types)))
    assert types["transl"] == "FLOAT[3]" and types["global_orient"] == "FLOAT[6]"
    assert types["pose"] == "FLOAT[6][37]" and types["joints"] == "FLOAT[3][38]"
    gap = con.execute("SELECT max(array_distance(joints[1], transl)) FROM frames").fetchone()[0]
    assert gap == 0.0  # joint 0 (duckdb index 1) is the pelvis, where transl is
    k, frame, x = con.execute("SELECT sample, frame, joints[5][3] FROM frames ORDER BY sample DESC, frame DESC "
                          "LIMIT 1").fetchone()
    assert x == pytest.approx(float(run.npz(k)["joints"][frame, 4, 2]))


def test_pandas_gives_joints_of_shape_t_38_3_equal_to_motion_npz(run) -> None:
    df = pd.read_parquet(run.out / "frames")  # README snippet
    s = df[(df.scene == run.scene_id) & (df["sample"] == 1)].sort_values("frame")
    joints = np.stack(s.joints.map(np.stack))  # (T, 38, 3)
    transl = np.stack(s.transl)  # (T, 3)
    z = run.npz(1)
    assert joints.shape == z["joints"].shape == (len(z["transl"]), 38, 3) and joints.dtype == np.float32
    np.testing.assert_array_equal(joints, z["joints"])
    np.testing.assert_array_equal(transl, z["transl"])
    np.testing.assert_array_equal(np.stack(s.pose.map(np.stack)).reshape(len(s), -1), z["pose"])
    assert list(s.action) == list(z["frame_actions"])


def test_schema_metadata_describes_units_axes_and_joints(run) -> None:
    meta = read_metadata(_frames_file(run))
    conv = meta["conventions"]
    z = run.npz(0)
    assert meta["format"] == "scenemotion.frames/2"
    assert (conv["units"], conv["up_axis"], conv["front_axis"]) == ("metre", "+z", "-y")
    assert conv["joint_names"] == meta["joint_names"] == list(z["joint_names"])
    assert conv["fps"] == meta["fps"] == float(z["fps"]) and conv["body_model"] == str(z["body_model"])
    assert "R00, R10, R20, R01, R11, R21" in conv["rotation_6d"]
    # the raw bytes are JSON too: any parquet reader's key-value metadata gives the same dict
    raw = pq.read_schema(_frames_file(run)).metadata[b"conventions"]
    assert json.loads(raw) == conv
    assert json.loads(str(z["conventions"])) == conv  # motion.npz carries the same description
    assert conv["joint_parents"] == list(z["joint_parents"])


def test_joint_parents_given_to_the_writer_reach_the_conventions(run, body, tmp_path) -> None:
    z = run.npz(0)
    sample = {"sample": 0, "transl": z["transl"], "global_orient": z["global_orient"], "pose": z["pose"],
              "joints": z["joints"], "frame_actions": z["frame_actions"]}
    meta = {"fps": float(z["fps"]), "body_model": str(z["body_model"]), "joint_names": list(body.joint_names),
            "joint_parents": list(body.parents), "scene_id": run.scene_id, "actions": ["sit", "stand"]}
    path = write_frames(tmp_path, run.scene_id, run.sequence_id, [sample], meta)
    conv = read_metadata(path)["conventions"]
    assert conv["joint_parents"] == [-1, *body.parents[1:]] and len(conv["joint_parents"]) == 38
    assert all(p < j for j, p in enumerate(conv["joint_parents"]))  # parents come before their children
    np.testing.assert_array_equal(frame_arrays(pq.read_table(path))["joints"], z["joints"])


def test_hugging_face_datasets_loads_the_frame_parquet_with_shapes(run, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    datasets = pytest.importorskip("datasets")
    files = sorted(str(p) for p in (run.out / "frames").rglob("*.parquet"))
    rows = datasets.load_dataset("parquet", data_files=files, split="train", cache_dir=str(tmp_path / "hf"))
    z = [run.npz(k) for k in (0, 1)]
    assert rows.num_rows == sum(len(s["transl"]) for s in z)
    assert {"scene_id", "sequence_id", "sample", "frame", "action"} <= set(rows.column_names)
    batch = rows.with_format("numpy")[:]
    assert batch["joints"].shape == (rows.num_rows, 38, 3) and batch["pose"].shape == (rows.num_rows, 37, 6)
    first = batch["sample"] == 0
    np.testing.assert_array_equal(batch["joints"][first][np.argsort(batch["frame"][first])], z[0]["joints"])
    assert set(batch["scene_id"]) == {run.scene_id}
