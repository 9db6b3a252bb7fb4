"""A versioned dataset of populated rooms: `<root>/<name>/<version>/` with a manifest written last.

    <version>/frames/scene=<id>/<sequence>.parquet   every frame of every sample (hive-partitioned)
    <version>/samples.parquet                        one row per sample: ids, seeds, length, metrics
    <version>/<scene>/<sequence>/sample_<k>/...       the populate files (motion.npz, preview, GLB)
    <version>/manifest.json                          inputs, digests, counts, metrics summary, files
    <root>/<name>/LATEST                             the newest complete version

The version is a digest of the inputs (scene sha256s, actions, samples, seed, config and checkpoint
digests): the same inputs give the same version, so a rerun rewrites nothing new, and any change of a
room, a setting or a model gives a new version beside the old ones.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenemotion.digest import sha256_file, sha256_json
from scenemotion.io.atomic import atomic_path, write_bytes_atomic, write_json_atomic

FORMAT = "scenemotion.dataset/1"
#: per-sample metrics summarised in the manifest (mean, min, max over the dataset's samples)
SUMMARY_METRICS = ("non_collision", "foot_skate_mps", "max_frame_jump_m", "duration_s", "path_length_m")


def dataset_version(inputs: dict[str, Any]) -> str:
    """`v-<12 hex>`: a digest of the dataset's inputs."""
    return "v-" + sha256_json(inputs)[:12]


def _sample_rows(report: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for scene_id, scene in sorted(report.get("scenes", {}).items()):
        for s in scene.get("samples", []):
            m = s.get("metrics", {})
            rows.append({"scene_id": scene_id, "sequence_id": s["sequence_id"], "sample": int(s["sample"]),
                         "seed": int(s["seed"]), "frames": int(m.get("frames", 0)),
                         **{k: float(m[k]) for k in SUMMARY_METRICS if k in m}, "folder": s.get("folder")})
    return rows


def write_manifest(version_dir: Path, name: str, version: str, inputs: dict[str, Any]) -> dict[str, Any]:
    """samples.parquet, manifest.json (last) and LATEST for a populated version folder; returns the manifest."""
    version_dir = Path(version_dir)
    report = json.loads((version_dir / "report.json").read_text())
    rows = _sample_rows(report)
    table = pa.Table.from_pylist(rows) if rows else pa.table({"scene_id": pa.array([], pa.string())})
    with atomic_path(version_dir / "samples.parquet") as tmp:
        pq.write_table(table, str(tmp))
    ok = {(sid, seq) for sid, scene in report.get("scenes", {}).items()
          for seq, rec in scene.get("sequences", {}).items() if rec.get("status") == "ok"}
    # only the frames of sequences that are ok now: a sequence that failed on this run keeps its earlier
    # files on disk (nothing written is deleted) but is not part of the version
    frames = sorted(p for p in (version_dir / "frames").rglob("*.parquet")
                    if (p.parent.name.removeprefix("scene="), p.stem) in ok)
    files = [{"path": str(p.relative_to(version_dir)), "sha256": sha256_file(p),
              "rows": pq.read_metadata(p).num_rows} for p in frames]
    metrics = {}
    for k in SUMMARY_METRICS:
        vals = np.array([r[k] for r in rows if k in r], dtype=float)
        if len(vals):
            metrics[k] = {"mean": round(float(vals.mean()), 6), "min": round(float(vals.min()), 6),
                          "max": round(float(vals.max()), 6)}
    old = version_dir / "manifest.json"
    created = None
    if old.exists():
        created = json.loads(old.read_text()).get("created")
    summary = report.get("summary", {})
    manifest = {"format": FORMAT, "name": name, "version": version,
                "created": created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "inputs": inputs,
                "counts": {"scenes": summary.get("scenes", 0), "failed_scenes": summary.get("failed", 0),
                           "sequences": sum(len(s.get("sequences", {})) for s in report.get("scenes", {}).values()),
                           "samples": len(rows), "frames": int(sum(f["rows"] for f in files))},
                "failures": {sid: s["error"] for sid, s in report.get("scenes", {}).items() if s["status"] != "ok"},
                "metrics": metrics, "files": files,
                "read_with": "pyarrow.dataset.dataset(<version>/frames, format='parquet', partitioning='hive')"}
    write_json_atomic(old, manifest)
    write_bytes_atomic(version_dir.parent / "LATEST", f"{version}\n".encode())
    return manifest
