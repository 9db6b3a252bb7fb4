"""The frame table of `populate`: `<out>/frames/scene=<scene_id>/<sequence_id>.parquet`, a row per frame of
every sample of one sequence (hive-partitioned by scene; README "Outputs of populate")."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa

from scenemotion.io.atomic import atomic_path
from scenemotion.io.tensors import json_metadata, tensor_array, write_parquet

#: per-frame quality columns of the frame table (`pipeline.quality.frame_measures`)
QUALITY_COLUMNS = ("non_collision", "penetration_m", "outside_room")


def frames_file(out: Path, scene_id: str, sequence_id: str) -> Path:
    return Path(out) / "frames" / f"scene={scene_id}" / f"{sequence_id}.parquet"


def write_frames(out: Path, scene_id: str, sequence_id: str, samples: Sequence[dict[str, np.ndarray]],
                 meta: dict[str, Any]) -> Path:
    """One parquet row per frame of every sample: sample, frame, action, transl, global_orient, pose, joints,
    and each frame's quality (`non_collision`, `penetration_m`, `outside_room`) when the samples have it."""
    tensors = ("transl", "global_orient", "pose", "joints")
    quality = [q for q in QUALITY_COLUMNS if all(q in s for s in samples)]
    cols: dict[str, list] = {k: [] for k in ("sample", "frame", "action", *tensors, *quality)}
    for s in samples:
        t = len(s["transl"])
        cols["sample"].append(np.full(t, int(s["sample"]), np.int32))
        cols["frame"].append(np.arange(t, dtype=np.int32))
        cols["action"].append(np.asarray(s["frame_actions"]).astype(str))
        for k in tensors:
            cols[k].append(np.asarray(s[k], np.float32))
        for k in quality:
            cols[k].append(np.asarray(s[k]))
    n = int(sum(len(a) for a in cols["frame"]))
    table = pa.table({
        "sequence_id": pa.array([sequence_id] * n, pa.string()),
        "sample": pa.array(np.concatenate(cols["sample"])),
        "frame": pa.array(np.concatenate(cols["frame"])),
        "action": pa.array(np.concatenate(cols["action"]), pa.string()),
        **{k: tensor_array(np.concatenate(cols[k])) for k in tensors},
        **{k: pa.array(np.concatenate(cols[k])) for k in quality},
    }).replace_schema_metadata(json_metadata(meta))
    path = frames_file(out, scene_id, sequence_id)
    with atomic_path(path) as tmp:
        write_parquet(table, str(tmp))
    return path
