"""The dataset browser's data: an output folder's reports turned into one row per sample (or failure).

Read by `scenemotion.browse.page` after populate / collection / generate_dataset: `<out>/report.json` (merged)
for scenes, sequences and samples, and the sequence reports of "partial" sequences for their failed samples
(the merged report does not carry them). Everything is sorted, so the same outputs give the same data.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Collection
from urllib.parse import quote

from scenemotion.errors import InputFileError

BROWSE_FORMAT = "scenemotion.browse/1"
#: metric columns shown first (in this order) when present; the other numeric metrics follow by name
DEFAULT_METRICS = ("non_collision", "contact", "penetration_max_m", "deep_penetration", "foot_skate_mps",
                   "floating_frames", "path_length_m", "frames", "duration_s")
#: the row fields before the metric values (`rows` in the page data are lists in this order)
ROW_FIELDS = ("scene", "sequence", "sample", "status", "error", "seed", "folder", "preview", "glb")


def read_report(out: Path) -> dict[str, Any]:
    """`<out>/report.json`, or an InputFileError naming `out` when there is none or it is not a report."""
    path = Path(out) / "report.json"
    if not path.is_file():
        raise InputFileError(out, "no report.json in this folder", "give the --out folder of a populate or "
                             "collection run (or a generate_dataset version folder)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputFileError(path, f"cannot be read as JSON ({exc})", "rerun populate or collection into this folder")
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), dict):
        raise InputFileError(path, "is not a scenemotion report (no \"scenes\")", "give the --out folder of a "
                             "populate or collection run")
    return doc


def flat_metrics(metrics: dict[str, Any] | None) -> dict[str, float | None]:
    """The numeric scalars of a sample's metrics, nested dicts one level deep as `gait.cadence_spm`; lists
    (per-anchor records) and booleans are left out, NaN / infinity become None (JSON has neither)."""
    flat: dict[str, float | None] = {}
    for key, value in (metrics or {}).items():
        items = value.items() if isinstance(value, dict) else [(None, value)]
        for sub, v in items:
            name = key if sub is None else f"{key}.{sub}"
            if v is None:
                flat[name] = None
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                flat[name] = float(v) if math.isfinite(v) else None
    return flat


def metric_order(names: set[str]) -> list[str]:
    """DEFAULT_METRICS that occur, then the others sorted by name."""
    return [m for m in DEFAULT_METRICS if m in names] + sorted(names - set(DEFAULT_METRICS))


def url_of(out: Path, rel: str | None, present: Collection[str] | None = None) -> str | None:
    """The page-relative URL of `rel` (a path under `out`, "/"-separated) when that file exists (in
    `present`, the files of an output store, when given), else None."""
    if not rel or not (rel in present if present is not None else (out / rel).is_file()):
        return None
    return "/".join(quote(part) for part in rel.split("/"))


def _failed_samples(out: Path, scene_id: str, sequence_id: str) -> list[dict[str, Any]]:
    """The `failed_samples` of one sequence's own report (empty when it cannot be read)."""
    try:
        rep = json.loads((out / scene_id / sequence_id / "report.json").read_text())
    except (OSError, json.JSONDecodeError):
        return []
    return [f for f in rep.get("failed_samples") or [] if isinstance(f, dict)]


def browse_data(out: str | Path, title: str | None = None, present: Collection[str] | None = None) -> dict[str, Any]:
    """The page's data for output folder `out`: scenes → sequences (status, error, actions), the metric
    columns, and one row per sample, per failed sample and per failed sequence (ROW_FIELDS + metric values);
    paths are relative to `out` and URL-quoted, so the folder can be copied or served anywhere. `present`:
    the files that exist (an output store's listing, whose local mirror may hold other machines' rooms only
    in the store); by default, the files under `out`."""
    out = Path(out)
    report = read_report(out)
    scenes: list[dict[str, Any]] = []
    raw_rows: list[tuple[list[Any], dict[str, float | None]]] = []
    for s_idx, scene_id in enumerate(sorted(report["scenes"])):
        scene = report["scenes"][scene_id]
        sequences = scene.get("sequences") or {}
        seq_ids = sorted(sequences)
        room = url_of(out, f"{scene_id}/room.glb", present)
        scenes.append({"id": scene_id, "status": scene.get("status"), "error": scene.get("error"), "room": room,
                       "sequences": [{"id": q, "status": sequences[q].get("status"), "error": sequences[q].get("error"),
                                      "actions": list(sequences[q].get("actions") or []),
                                      "seed": sequences[q].get("seed")} for q in seq_ids]})
        by_seq: dict[str, list[dict[str, Any]]] = {}
        for sample in scene.get("samples") or []:
            by_seq.setdefault(sample.get("sequence_id"), []).append(sample)
        for q_idx, seq_id in enumerate(seq_ids):
            seq = sequences[seq_id]
            status = seq.get("status")
            kept = status not in ("ok", "partial")  # samples listed under a failed sequence: from an earlier run
            for sample in sorted(by_seq.get(seq_id, []), key=lambda r: (r.get("sample") is None, r.get("sample"))):
                folder = sample.get("folder")
                row = [s_idx, q_idx, sample.get("sample"), "earlier" if kept else "ok",
                       f"from an earlier run; this sequence's last run failed: {seq.get('error')}" if kept else None,
                       sample.get("seed"), folder, url_of(out, f"{folder}/preview.png" if folder else None, present),
                       url_of(out, f"{folder}/motion.glb" if folder else None, present)]
                raw_rows.append((row, flat_metrics(sample.get("metrics"))))
            if status == "partial":
                for f in sorted(_failed_samples(out, scene_id, seq_id), key=lambda r: r.get("sample") or 0):
                    error = f"{f.get('stage')}: {f.get('error')}" if f.get("stage") else f.get("error")
                    raw_rows.append(([s_idx, q_idx, f.get("sample"), "failed", error, f.get("seed"), None, None,
                                      None], {}))
            elif status != "ok":
                raw_rows.append(([s_idx, q_idx, None, "failed", seq.get("error") or f"status {status}", seq.get("seed"),
                                  None, None, None], {}))
    names = metric_order({k for _, m in raw_rows for k in m})
    rows = [row + [m.get(k) for k in names] for row, m in raw_rows]
    summary = {"scenes": len(scenes), "sequences": sum(len(s["sequences"]) for s in scenes),
               "samples": sum(r[3] == "ok" for r in rows), "failed": sum(r[3] == "failed" for r in rows),
               "earlier": sum(r[3] == "earlier" for r in rows)}
    return {"format": BROWSE_FORMAT, "title": title or "scenemotion outputs", "fields": list(ROW_FIELDS),
            "metrics": names, "default_metrics": [m for m in DEFAULT_METRICS if m in names], "scenes": scenes,
            "rows": rows, "summary": summary}
