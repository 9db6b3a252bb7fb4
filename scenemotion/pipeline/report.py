"""The report schema: one `report.json` per sequence and the merged `<out>/report.json` (format
`scenemotion.report/1`), the same whether `populate` or a collection wrote it.

    <out>/<scene_id>/<sequence_id>/report.json   status ("ok" / "failed"), error, digests, timings, samples
    <out>/report.json                            every sequence report of `<out>`, merged per scene
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import pyarrow.parquet as pq

from scenemotion.digest import sha256_file
from scenemotion.io.atomic import write_json_atomic
from scenemotion.io.frame_table import frames_file
from scenemotion.io.publish import Publisher
from scenemotion.pipeline.outputs import sequence_folder

if TYPE_CHECKING:  # annotations only
    from scenemotion.pipeline.request import SequenceJob
    from scenemotion.pipeline.results import SampleResult

REPORT_FORMAT = "scenemotion.report/1"


def report_path(job: SequenceJob) -> Path:
    """`<out>/<scene_id>/<sequence_id>/report.json` of a job that writes outputs."""
    return sequence_folder(str(job.out), job.scene_id, job.sequence_id) / "report.json"


def sequence_base(job: SequenceJob) -> dict[str, Any]:
    """The fields every report entry of a sequence starts with."""
    base = {"scene": job.scene, "actions": list(job.actions), "seed": int(job.seed),
            "samples_requested": int(job.samples), "config_digest": job.config.digest()}
    if job.room.region is not None:
        base["region"] = job.room.region.to_json()
    return base


def ok_entry(job: SequenceJob, digests: dict[str, Any], timings: dict[str, float], cache_hit: bool,
             samples: Sequence[SampleResult], failed: dict[int, tuple[int, Any]] | None = None) -> dict[str, Any]:
    """This sequence's entry of report.json when its stages ran: digests, timings, stage keys, every made
    sample's metrics, timings and folder (relative to `out`), and the samples that failed with their
    seed, stage and error (`failed`: sample → (seed, SampleFailure)). Status "ok", or "partial" when
    some samples failed."""
    out = Path(str(job.out)) if job.out is not None else None
    failed = failed or {}
    return {**sequence_base(job), "status": "partial" if failed else "ok", "error": None, "digests": digests,
            "timings_s": {k: round(v, 4) for k, v in timings.items()},
            "preprocess_cache_hit": cache_hit,
            "samples": [{"sample": r.index, "seed": r.seed, "digests": digests, "metrics": r.metrics,
                         "timings_s": r.timings_s,
                         "folder": str(r.folder.relative_to(out)) if (r.folder and out) else None}
                        for r in samples],
            "failed_samples": [{"sample": k, "seed": seed, "stage": f.stage, "error": f.error}
                               for k, (seed, f) in sorted(failed.items())],
            "stage_keys": dict(job.keys)}


def failed_entry(job: SequenceJob, exc: BaseException | str,
                 kept: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """This sequence's entry of report.json when a stage raised `exc` (or died with the message `exc`);
    `kept`: the samples of an earlier run still on disk (folders and frame rows), listed so that the report
    and the frame table agree."""
    error = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    entry = {**sequence_base(job), "status": "failed", "error": error, "samples": list(kept)}
    if kept:
        entry["samples_from_earlier_run"] = True
    return entry


def sequence_file_digests(job: SequenceJob) -> dict[str, dict[str, Any]]:
    """Path (relative to `out`) → sha256, bytes (and rows of the frame table) of every file the sequence
    publishes besides its report: its sample files, its frame rows, the room's GLB."""
    out = Path(str(job.out))
    folder = sequence_folder(out, job.scene_id, job.sequence_id)
    files = [p for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "report.json"
             and not any(part.startswith(".") for part in p.relative_to(folder).parts)]
    frames = frames_file(out, job.scene_id, job.sequence_id)
    files += [p for p in (frames, out / job.scene_id / "room.glb") if p.is_file()]
    digests = {}
    for p in files:
        entry: dict[str, Any] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
        if p == frames:
            entry["rows"] = pq.read_metadata(p).num_rows
        digests[str(p.relative_to(out))] = entry
    return digests


def publish_sequence(job: SequenceJob, made_samples: bool) -> None:
    """Publish the sequence to the job's output store (`io.publish`): when this run made samples, its sample
    files, then its frame rows and the room's GLB, then report.json, then the objects an earlier run left in
    the sequence folder are removed; when it failed, only its report (the earlier samples stay as they are)."""
    if not job.room.publish:
        return
    pub, out = Publisher(job.room.publish), Path(str(job.out))
    folder = str(sequence_folder(out, job.scene_id, job.sequence_id).relative_to(out))
    if not made_samples:
        pub.put_files(out, [f"{folder}/report.json"])
        return
    # the sample files first, then the frame rows and the room (what readers of the sequence look up by
    # its report), the report last, then the stale objects of an earlier run
    extras = [frames_file(out, job.scene_id, job.sequence_id), out / job.scene_id / "room.glb"]
    pub.put_tree(out, folder, before_last=[str(p.relative_to(out)) for p in extras if p.is_file()],
                 last=("report.json",), prune=True)


def write_sequence_report(job: SequenceJob, entry: dict[str, Any], merge: bool = True) -> Path:
    """The job's `report.json` (published with the sequence when the job has an output store), then (with
    `merge`) the merged `<out>/report.json`.

    Concurrent writers can each merge and the last rename wins, possibly without another's sequence: a
    collection therefore writes with `merge=False` and merges once when every room is done."""
    path = report_path(job)
    made = entry.get("status") in ("ok", "partial")
    if job.room.publish and made:  # what a dataset manifest lists, without reading the objects back
        entry = {**entry, "files": sequence_file_digests(job)}
    write_json_atomic(path, {"format": REPORT_FORMAT, "scene_id": job.scene_id, "sequence_id": job.sequence_id,
                             **entry})
    publish_sequence(job, made)
    if merge and job.room.publish:
        merge_store_reports(job.room.publish, Path(str(job.out)))
    elif merge:
        merge_reports(Path(str(job.out)))
    return path


def record_failure(job: SequenceJob, exc: BaseException | str, merge: bool) -> None:
    """The sequence's report says "failed" with the error; its earlier outputs, if any, are kept as they are
    and stay listed in the report (marked `samples_from_earlier_run`), so report and frame table agree.
    Nothing is raised when the report itself cannot be written (the caller holds the error)."""
    if job.out is None:
        return
    try:
        write_sequence_report(job, failed_entry(job, exc, _samples_on_disk(job)), merge=merge)
    except Exception:  # noqa: BLE001 — the outcome still carries the error; the report cannot be written
        pass


def _samples_on_disk(job: SequenceJob) -> list[dict[str, Any]]:
    """The samples of the sequence's previous report whose folders still exist."""
    previous = read_sequence_report(job) or {}
    return [s for s in previous.get("samples", []) if s.get("folder") and sample_folder_exists(job, s["folder"])]


def sample_folder_exists(job: SequenceJob, folder: str) -> bool:
    """Whether the sample folder `folder` (relative to `out`) exists: in the output store when the job has one."""
    if job.room.publish:
        return Publisher(job.room.publish).has_folder(folder)
    return (Path(str(job.out)) / folder).is_dir()


def read_sequence_report(job: SequenceJob) -> dict[str, Any] | None:
    """The job's report.json, or None when it is missing or unreadable; with an output store, the store's
    copy (pulled into the local mirror: another machine may have written it)."""
    path = report_path(job)
    if job.room.publish:
        pub, out = Publisher(job.room.publish), Path(str(job.out))
        if not pub.pull(str(path.relative_to(out)), out):
            path.unlink(missing_ok=True)  # the store is the truth: a mirror's copy of a removed report is stale
            return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def scenes_recorded(out: str | Path, scene_id: str) -> set[str]:
    """The scene paths that the sequence reports under `<out>/<scene_id>/` were made from (empty: none)."""
    found = set()
    for path in sorted(Path(out, scene_id).glob("*/report.json")):
        try:
            rep = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if rep.get("format") == REPORT_FORMAT and isinstance(rep.get("scene"), str):
            found.add(rep["scene"])
    return found


def merge_reports(out: Path) -> dict[str, Any]:
    """Rebuild `<out>/report.json` from every `<scene>/<sequence>/report.json` under `out` (sorted, so the
    merge is deterministic and any worker may run it): a scene is "failed" when any of its sequences failed,
    "partial" when some of its samples did."""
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
        if rep.get("region") is not None:
            sc["region"] = rep["region"]
        sc["samples"].extend({"sequence_id": rep["sequence_id"], **s} for s in rep.get("samples", []))
        if rep.get("status") == "partial" and sc["status"] == "ok":
            sc["status"] = "partial"
        if rep.get("status") not in ("ok", "partial"):
            sc["status"] = "failed"
            sc["error"] = sc["error"] or rep.get("error")
    doc = {"format": REPORT_FORMAT, "scenes": scenes,
           "summary": {"scenes": len(scenes), "failed": sum(s["status"] == "failed" for s in scenes.values()),
                       "samples": sum(len(s["samples"]) for s in scenes.values())}}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "report.json", doc)
    return doc


def merge_store_reports(uri: str, mirror: Path) -> dict[str, Any]:
    """`merge_reports` for an output store: every sequence report of `uri` pulled into the local `mirror`
    (reports the store no longer has are dropped from it), merged there, and `report.json` published."""
    pub, mirror = Publisher(uri), Path(mirror)
    remote = set(pub.glob("*/*/report.json"))
    for rel in sorted(remote):
        pub.pull(rel, mirror)
    for path in mirror.glob("*/*/report.json"):
        if str(path.relative_to(mirror)) not in remote:
            path.unlink()
    doc = merge_reports(mirror)
    pub.put_files(mirror, ["report.json"])
    return doc

