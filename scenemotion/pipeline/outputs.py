"""The files of `populate` (DESIGN.md "Outputs of populate"), each written atomically.

    <out>/<scene_id>/<sequence_id>/sample_<k>/motion.npz    arrays of one sample (keys: MOTION_KEYS)
    <out>/<scene_id>/<sequence_id>/sample_<k>/preview.png   top view + side views at the anchors
    <out>/<scene_id>/<sequence_id>/sample_<k>/motion.glb    the animated body in the room (Blender opens it)
    <out>/<scene_id>/<sequence_id>/report.json              this sequence: status, error, per-sample metrics
    <out>/frames/scene=<scene_id>/<sequence_id>.parquet     a row per frame of every sample (hive-partitioned)
    <out>/report.json                                       every sequence report of `<out>`, merged per scene

A sample folder is assembled under a temporary name and renamed into place when complete, so a
failure leaves no partial sample; a rerun replaces the folder whole.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pyarrow as pa

from scenemotion.io.atomic import atomic_path, write_json_atomic
from scenemotion.io.tensors import json_metadata, tensor_array, write_parquet

REPORT_FORMAT = "scenemotion.report/1"
MOTION_KEYS = ("fps", "transl", "global_orient", "pose", "joints", "joint_names", "actions", "anchor_frames", "path",
               "body_model")


def sequence_folder(out: Path, scene_id: str, sequence_id: str) -> Path:
    return Path(out) / scene_id / sequence_id


def write_sample_folder(folder: Path, writers: Sequence[Callable[[Path], Any]]) -> Path:
    """Run each writer on a fresh staging folder, then move it to `folder` (replacing an old one whole)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    stage = folder.parent / f".{folder.name}.tmp-{uuid.uuid4().hex[:8]}"
    stage.mkdir()
    try:
        for write in writers:
            write(stage)
        old = None
        if folder.exists():
            old = folder.parent / f".{folder.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(folder, old)
        os.replace(stage, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return folder


def frames_file(out: Path, scene_id: str, sequence_id: str) -> Path:
    return Path(out) / "frames" / f"scene={scene_id}" / f"{sequence_id}.parquet"


def write_frames(out: Path, scene_id: str, sequence_id: str, samples: Sequence[dict[str, np.ndarray]],
                 meta: dict[str, Any]) -> Path:
    """One parquet row per frame of every sample: sample, frame, action, transl, global_orient, pose, joints."""
    cols: dict[str, list] = {k: [] for k in ("sample", "frame", "action", "transl", "global_orient", "pose", "joints")}
    for s in samples:
        t = len(s["transl"])
        cols["sample"].append(np.full(t, int(s["sample"]), np.int32))
        cols["frame"].append(np.arange(t, dtype=np.int32))
        cols["action"].append(np.asarray(s["frame_actions"]).astype(str))
        for k in ("transl", "global_orient", "pose", "joints"):
            cols[k].append(np.asarray(s[k], np.float32))
    n = int(sum(len(a) for a in cols["frame"]))
    table = pa.table({
        "sequence_id": pa.array([sequence_id] * n, pa.string()),
        "sample": pa.array(np.concatenate(cols["sample"])),
        "frame": pa.array(np.concatenate(cols["frame"])),
        "action": pa.array(np.concatenate(cols["action"]), pa.string()),
        **{k: tensor_array(np.concatenate(cols[k])) for k in ("transl", "global_orient", "pose", "joints")},
    }).replace_schema_metadata(json_metadata(meta))
    path = frames_file(out, scene_id, sequence_id)
    with atomic_path(path) as tmp:
        write_parquet(table, str(tmp))
    return path


def write_sequence_report(out: Path, scene_id: str, sequence_id: str, entry: dict[str, Any],
                          merge: bool = True) -> Path:
    """`<out>/<scene_id>/<sequence_id>/report.json`, then (with `merge`) the merged `<out>/report.json`.

    Concurrent writers can each merge and the last rename wins, possibly without another's sequence: a
    collection therefore writes with `merge=False` and merges once when every room is done."""
    path = sequence_folder(out, scene_id, sequence_id) / "report.json"
    write_json_atomic(path, {"format": REPORT_FORMAT, "scene_id": scene_id, "sequence_id": sequence_id, **entry})
    if merge:
        merge_reports(out)
    return path


def merge_reports(out: Path) -> dict[str, Any]:
    """Rebuild `<out>/report.json` from every `<scene>/<sequence>/report.json` under `out` (sorted, so the
    merge is deterministic and any worker may run it): a scene is "failed" when any of its sequences failed."""
    out = Path(out)
    scenes: dict[str, dict[str, Any]] = {}
    for path in sorted(out.glob("*/*/report.json")):
        try:
            rep = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue  # being replaced right now; the writer merges again after
        if rep.get("format") != REPORT_FORMAT:
            continue
        sc = scenes.setdefault(rep["scene_id"], {"status": "ok", "error": None, "sequences": {}, "samples": []})
        sc["sequences"][rep["sequence_id"]] = {k: rep.get(k) for k in ("status", "error", "actions", "seed", "scene",
                                                                         "digests", "timings_s")}
        sc["samples"].extend({"sequence_id": rep["sequence_id"], **s} for s in rep.get("samples", []))
        if rep.get("status") != "ok":
            sc["status"] = "failed"
            sc["error"] = sc["error"] or rep.get("error")
    doc = {"format": REPORT_FORMAT, "scenes": scenes,
           "summary": {"scenes": len(scenes), "failed": sum(s["status"] != "ok" for s in scenes.values()),
                       "samples": sum(len(s["samples"]) for s in scenes.values())}}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "report.json", doc)
    return doc
