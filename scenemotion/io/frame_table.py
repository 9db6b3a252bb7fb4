"""The frame table of `populate`: `<out>/frames/scene=<scene_id>/<sequence_id>.parquet`, a row per frame of
every sample of one sequence (hive-partitioned by scene; README "Outputs of populate").

Columns are plain parquet types that pyarrow, duckdb, pandas and Hugging Face `datasets` all read with
their shapes: arrays are nested fixed-size lists (`joints` (J, 3) is `fixed_size_list<fixed_size_list<
float, 3>, J>`, duckdb `FLOAT[][]` cast to `FLOAT[3][J]` by the README's view). The schema metadata holds
the file's description: `format`, `fps`, `body_model`, `joint_names`, `scene_id`, `actions` and
`conventions` (`scenemotion.io.conventions`: units, axes, 6D order, skeleton), each a JSON value.
Frame tables written before format 2 stored the arrays as `fixed_shape_tensor`; `frame_arrays` reads both.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenemotion.io.atomic import atomic_path
from scenemotion.io.conventions import CONVENTIONS_FORMAT, WORLD, conventions
from scenemotion.io.tensors import array_column, fixed_list_array, json_metadata, write_parquet

#: the schema metadata's `format`; 1 (no tag) stored the arrays as `fixed_shape_tensor` columns
FRAME_TABLE_FORMAT = "scenemotion.frames/2"
#: per-frame quality columns of the frame table (`pipeline.quality.frame_measures`)
QUALITY_COLUMNS = ("non_collision", "penetration_m", "outside_room")
#: the array columns, each frame's cell: transl (3,), global_orient (6,), pose (B, 6), joints (J, 3)
ARRAY_COLUMNS = ("transl", "global_orient", "pose", "joints")


def frames_file(out: Path, scene_id: str, sequence_id: str) -> Path:
    return Path(out) / "frames" / f"scene={scene_id}" / f"{sequence_id}.parquet"


def _cells(s: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One sample's arrays in the table's cell shapes: the pose code (T, 6B) as B 6D blocks (T, B, 6)."""
    t = len(s["transl"])
    pose = np.asarray(s["pose"], np.float32)
    if pose.shape[1] % 6:
        raise ValueError(f"pose code of width {pose.shape[1]} is not 6D blocks; conventions say 6 per bone")
    return {"transl": np.asarray(s["transl"], np.float32).reshape(t, 3),
            "global_orient": np.asarray(s["global_orient"], np.float32).reshape(t, 6),
            "pose": pose.reshape(t, -1, 6), "joints": np.asarray(s["joints"], np.float32)}


def frame_metadata(meta: dict[str, Any]) -> dict[bytes, bytes]:
    """The schema metadata of a frame table: `meta` (fps, body_model, joint_names, scene_id, actions and,
    when given, joint_parents) plus `format` and `conventions` (joint parents only when `meta` has them)."""
    names = [str(n) for n in meta.get("joint_names", [])]
    parents = meta.get("joint_parents")
    if parents is not None:
        conv = conventions(names, parents, float(meta["fps"]), str(meta["body_model"]))
    else:  # a caller without the skeleton (outputs.py passes it): everything but the parents
        conv = {"format": CONVENTIONS_FORMAT, **WORLD, "fps": float(meta["fps"]), "body_model": str(meta["body_model"]),
                "joint_names": names, "root_joint": f"{names[0]} (the pelvis)" if names else None}
    return json_metadata({"format": FRAME_TABLE_FORMAT, **meta, "conventions": conv})


def write_frames(out: Path, scene_id: str, sequence_id: str, samples: Sequence[dict[str, np.ndarray]],
                 meta: dict[str, Any]) -> Path:
    """One parquet row per frame of every sample: scene_id, sequence_id, sample, frame, fps, action, transl,
    global_orient, pose, joints, and each frame's quality (`non_collision`, `penetration_m`, `outside_room`)
    when the samples have it. `meta`: fps, body_model, joint_names, scene_id, actions, optional joint_parents."""
    quality = [q for q in QUALITY_COLUMNS if all(q in s for s in samples)]
    cols: dict[str, list] = {k: [] for k in ("sample", "frame", "action", *ARRAY_COLUMNS, *quality)}
    for s in samples:
        t = len(s["transl"])
        cols["sample"].append(np.full(t, int(s["sample"]), np.int32))
        cols["frame"].append(np.arange(t, dtype=np.int32))
        cols["action"].append(np.asarray(s["frame_actions"]).astype(str))
        for k, v in _cells(s).items():
            cols[k].append(v)
        for k in quality:
            cols[k].append(np.asarray(s[k]))
    n = int(sum(len(a) for a in cols["frame"]))
    table = pa.table({
        "scene_id": pa.array([scene_id] * n, pa.string()),
        "sequence_id": pa.array([sequence_id] * n, pa.string()),
        "sample": pa.array(np.concatenate(cols["sample"])),
        "frame": pa.array(np.concatenate(cols["frame"])),
        "fps": pa.array(np.full(n, float(meta["fps"]), np.float32)),
        "action": pa.array(np.concatenate(cols["action"]), pa.string()),
        **{k: fixed_list_array(np.concatenate(cols[k])) for k in ARRAY_COLUMNS},
        **{k: pa.array(np.concatenate(cols[k])) for k in quality},
    }).replace_schema_metadata(frame_metadata(meta))
    path = frames_file(out, scene_id, sequence_id)
    with atomic_path(path) as tmp:
        write_parquet(table, str(tmp))
    return path


def read_metadata(path: str | Path) -> dict[str, Any]:
    """A frame table's schema metadata, each value decoded from JSON (`conventions` as a dict)."""
    raw = pq.read_schema(path).metadata or {}
    return {k.decode(): json.loads(v) for k, v in raw.items() if not k.startswith(b"ARROW:")}


def frame_arrays(table: pa.Table) -> dict[str, np.ndarray]:
    """The array columns of a frame table (this format or the older tensor one) as numpy arrays:
    transl (N, 3), global_orient (N, 6), pose (N, 6B) as the pose code, joints (N, J, 3)."""
    out = {k: array_column(table, k) for k in ARRAY_COLUMNS if k in table.column_names}
    if "pose" in out:
        out["pose"] = out["pose"].reshape(len(out["pose"]), -1)
    return out
