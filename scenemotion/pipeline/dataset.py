"""A versioned dataset of populated rooms: `<root>/<name>/<version>/` with a manifest written last.

    <version>/frames/scene=<id>/<sequence>.parquet   every frame of every sample (hive-partitioned)
    <version>/samples.parquet                        one row per sample: ids, seeds, length, metrics
    <version>/<scene>/<sequence>/sample_<k>/...       the populate files (motion.npz, preview, GLB)
    <version>/manifest.json                          inputs, digests, counts, metrics summary, every file's sha256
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
from scenemotion.io.publish import Publisher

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


def _sequence_of(rel: str) -> tuple[str, str] | None:
    """(scene id, sequence id) of a file of one sequence (its folder, or its frame rows); None for the rest."""
    parts = rel.split("/")
    if parts[0] == "frames" and len(parts) == 3 and parts[1].startswith("scene="):
        return parts[1].removeprefix("scene="), parts[2].removesuffix(".parquet")
    if len(parts) >= 3 and parts[0] != "frames":
        return parts[0], parts[1]
    return None


def _listed(rel: str, ok: set[tuple[str, str]]) -> bool:
    """Whether a file belongs in the version: not the manifest, no staging name, not of a sequence that failed
    on this run (it keeps its earlier files, which are not part of the version)."""
    if rel == "manifest.json" or any(p.startswith(".") for p in rel.split("/")):
        return False
    seq = _sequence_of(rel)
    return seq is None or seq in ok


def store_digests(version_dir: Path, store: Publisher, rels: list[str],
                  ok: set[tuple[str, str]]) -> dict[str, tuple[Any, ...]]:
    """(sha256, bytes[, rows]) of every object `rels` of a version in an output store, without reading the
    objects back where it can: a sequence's files from its report (`files`, recorded as it was published),
    the files this process wrote or pulled from their copy in the mirror; any other object is streamed."""
    known: dict[str, tuple[Any, ...]] = {}
    for scene_id, seq in sorted(ok):
        try:
            rep = json.loads((version_dir / scene_id / seq / "report.json").read_text())
        except (OSError, json.JSONDecodeError):
            continue
        for rel, f in (rep.get("files") or {}).items():
            known[rel] = (f["sha256"], f["bytes"], *([f["rows"]] if "rows" in f else []))
    digests: dict[str, tuple[Any, ...]] = {}
    for rel in rels:
        local = version_dir / rel
        if rel in known:
            digests[rel] = known[rel]
        elif local.is_file() and local.stat().st_size == store.fs.size(store.key(rel)):
            digests[rel] = (sha256_file(local), local.stat().st_size)
        else:
            digests[rel] = store.sha256(rel)
    return digests


def write_manifest(version_dir: Path, name: str, version: str, inputs: dict[str, Any],
                   store: Publisher | None = None) -> dict[str, Any]:
    """samples.parquet, manifest.json (last) and LATEST for a populated version folder; returns the manifest.

    `files` lists every file of the version (path, sha256, bytes; frame rows for the frame table); with a
    `store` (the version's output store, `io.publish`) the files are those of the store and samples.parquet,
    the manifest and LATEST are published there, the manifest last."""
    version_dir = Path(version_dir)
    report = json.loads((version_dir / "report.json").read_text())
    rows = _sample_rows(report)
    table = pa.Table.from_pylist(rows) if rows else pa.table({"scene_id": pa.array([], pa.string())})
    with atomic_path(version_dir / "samples.parquet") as tmp:
        pq.write_table(table, str(tmp))
    if store is not None:
        store.put_files(version_dir, ["samples.parquet"])
    ok = {(sid, seq) for sid, scene in report.get("scenes", {}).items()
          for seq, rec in scene.get("sequences", {}).items() if rec.get("status") in ("ok", "partial")}
    if store is not None:
        rels = [r for r in store.files() if _listed(r, ok)]
        digests = store_digests(version_dir, store, rels, ok)
    else:
        rels = sorted(str(p.relative_to(version_dir)) for p in version_dir.rglob("*") if p.is_file())
        rels = [r for r in rels if _listed(r, ok)]
        digests = {r: (sha256_file(version_dir / r), (version_dir / r).stat().st_size) for r in rels}
    files = []
    for rel in rels:
        entry: dict[str, Any] = {"path": rel, "sha256": digests[rel][0], "bytes": int(digests[rel][1])}
        if rel.startswith("frames/") and rel.endswith(".parquet"):
            n_rows = digests[rel][2] if len(digests[rel]) > 2 else None
            if n_rows is None:
                if store is not None and not (version_dir / rel).is_file():
                    store.pull(rel, version_dir)
                n_rows = pq.read_metadata(version_dir / rel).num_rows
            entry["rows"] = int(n_rows)
        files.append(entry)
    metrics = {}
    for k in SUMMARY_METRICS:
        vals = np.array([r[k] for r in rows if k in r], dtype=float)
        if len(vals):
            metrics[k] = {"mean": round(float(vals.mean()), 6), "min": round(float(vals.min()), 6),
                          "max": round(float(vals.max()), 6)}
    old = version_dir / "manifest.json"
    if store is not None:
        store.pull("manifest.json", version_dir)
    created = None
    if old.exists():
        created = json.loads(old.read_text()).get("created")
    summary = report.get("summary", {})
    manifest = {"format": FORMAT, "name": name, "version": version,
                "created": created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "inputs": inputs,
                "counts": {"scenes": summary.get("scenes", 0), "failed_scenes": summary.get("failed", 0),
                           "sequences": sum(len(s.get("sequences", {})) for s in report.get("scenes", {}).values()),
                           "samples": len(rows), "frames": int(sum(f.get("rows", 0) for f in files))},
                "failures": {sid: s["error"] for sid, s in report.get("scenes", {}).items() if s["status"] != "ok"},
                "metrics": metrics, "files": files,
                "read_with": "pyarrow.dataset.dataset(<version>/frames, format='parquet', partitioning='hive')"}
    write_json_atomic(old, manifest)
    if store is None:
        write_bytes_atomic(version_dir.parent / "LATEST", f"{version}\n".encode())
        return manifest
    store.put_files(version_dir, ["manifest.json"])
    latest = version_dir / ".LATEST"  # a staging name: never listed, never published as it is
    latest.write_text(f"{version}\n")
    try:
        Publisher(store.uri.rsplit("/", 1)[0]).put(latest, "LATEST")
    finally:
        latest.unlink(missing_ok=True)
    return manifest
