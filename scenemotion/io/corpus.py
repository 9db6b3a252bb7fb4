"""The corpus on disk: one parquet file per room (a row per frame), hive-partitioned by split.

`<out>/frames/split=train/<room_id>.parquet` and `split=test/...`, plus `<out>/manifest.json`
written last (rooms, split, label counts, config, digests). Columns per frame: `room_id`,
`sequence_id`, `frame`, `source`, `action`, `transl` (3,), `global_orient` (6,) in 6D, `pose`
(D,) in the shared pose code, `joints` (J, 3) world positions, `max_penetration_m`. The schema
metadata carries fps, the body model, joint and bone names.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from scenemotion.io.atomic import atomic_path
from scenemotion.io.tensors import json_metadata, tensor_array, tensor_column, write_parquet

FORMAT = "scenemotion.corpus/1"
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class FrameTable:
    """Frames of one room (or mocap source) ready to store; arrays share the first axis T."""

    room_id: str
    split: str
    source: str
    sequence_ids: np.ndarray  # (T,) str
    frames: np.ndarray  # (T,) int32, index within the sequence
    actions: np.ndarray  # (T,) str
    transl: np.ndarray  # (T, 3)
    global_orient: np.ndarray  # (T, 6)
    pose: np.ndarray  # (T, D)
    joints: np.ndarray  # (T, J, 3)
    max_penetration_m: np.ndarray  # (T,)


def room_file(out: Path, split: str, room_id: str) -> Path:
    return out / "frames" / f"split={split}" / f"{room_id}.parquet"


def write_room(out: Path, table: FrameTable, meta: dict[str, Any]) -> Path:
    """Write one room's frames atomically; returns the file."""
    n = len(table.frames)
    arrow = pa.table({
        "room_id": pa.array([table.room_id] * n, pa.string()),
        "sequence_id": pa.array(table.sequence_ids.astype(str), pa.string()),
        "frame": pa.array(table.frames.astype(np.int32)),
        "source": pa.array([table.source] * n, pa.string()),
        "action": pa.array(table.actions.astype(str), pa.string()),
        "transl": tensor_array(table.transl.astype(np.float32)),
        "global_orient": tensor_array(table.global_orient.astype(np.float32)),
        "pose": tensor_array(table.pose.astype(np.float32)),
        "joints": tensor_array(table.joints.astype(np.float32)),
        "max_penetration_m": pa.array(table.max_penetration_m.astype(np.float32)),
    }).replace_schema_metadata(json_metadata(meta))
    path = room_file(out, table.split, table.room_id)
    with atomic_path(path) as tmp:
        write_parquet(arrow, str(tmp))
    return path


@dataclass(frozen=True)
class Corpus:
    """A loaded corpus (or one split of it) as numpy arrays, row per frame."""

    room_id: np.ndarray
    sequence_id: np.ndarray
    frame: np.ndarray
    source: np.ndarray
    action: np.ndarray
    split: np.ndarray
    transl: np.ndarray
    global_orient: np.ndarray
    pose: np.ndarray
    joints: np.ndarray
    max_penetration_m: np.ndarray
    meta: dict[str, Any]

    def __len__(self) -> int:
        return len(self.frame)

    def select(self, mask: np.ndarray) -> "Corpus":
        fields = {k: v[mask] for k, v in self.__dict__.items() if isinstance(v, np.ndarray)}
        return Corpus(**fields, meta=self.meta)


def read_manifest(out: str | Path) -> dict[str, Any]:
    return json.loads((Path(out) / MANIFEST).read_text())


def load_corpus(out: str | Path, split: str | None = None) -> Corpus:
    """Read the corpus at `out` (all splits, or `split`) into memory."""
    out = Path(out)
    manifest = read_manifest(out)
    dataset = ds.dataset(out / "frames", format="parquet", partitioning="hive")
    table = dataset.to_table(filter=None if split is None else ds.field("split") == split)
    table = table.sort_by([("room_id", "ascending"), ("sequence_id", "ascending"), ("frame", "ascending")])
    first = pq.read_schema(next((out / "frames").rglob("*.parquet")))
    meta = {k.decode(): json.loads(v) for k, v in (first.metadata or {}).items()}
    meta["manifest"] = manifest
    col = lambda name: table.column(name).to_numpy(zero_copy_only=False)  # noqa: E731
    return Corpus(room_id=col("room_id"), sequence_id=col("sequence_id"), frame=col("frame"), source=col("source"),
                  action=col("action"), split=np.asarray(table.column("split").to_pylist()),
                  transl=tensor_column(table, "transl"), global_orient=tensor_column(table, "global_orient"),
                  pose=tensor_column(table, "pose"), joints=tensor_column(table, "joints"),
                  max_penetration_m=col("max_penetration_m"), meta=meta)
