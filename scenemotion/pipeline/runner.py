"""The one orchestrator of a room: every action sequence through the stages in order, one preprocessing
shared by the room's sequences, each failure recorded in the sequence's report and the outcome.

How a stage is called is the caller's: `populate` runs the stage bodies in this process (`InProcess`),
a collection calls the Prefect task of each stage (`tasks.room`). Either way `run_room` never raises for
a bad room, so the other rooms of a collection finish.
"""

from __future__ import annotations

import resource
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

from scenemotion.geometry.scene import scene_digest
from scenemotion.ids import STAGES
from scenemotion.pipeline.context import SampleCallback, StageContext, scene_file
from scenemotion.pipeline.models import PipelineModels
from scenemotion.pipeline.report import record_failure
from scenemotion.pipeline.request import RoomJob, SequenceJob
from scenemotion.pipeline.stages import StageRef, result_exists, run_stage
from scenemotion.pipeline.store import MemoryStore

#: what a stage call reports: key, cached (a cache hit or a result found in the stores), compute_s, call_s, uri
StageRecord = dict[str, Any]
#: runs `stage` of a job and says how it went
StageCall = Callable[[str, SequenceJob], StageRecord]


def stage_record(ref: StageRef, cached: bool, call_s: float) -> StageRecord:
    """The record of one stage call from the stage's reference."""
    seconds = ref["seconds"]
    compute = 0.0 if cached else float(sum(seconds) if isinstance(seconds, list) else seconds)
    return {"key": ref["key"], "cached": bool(cached), "compute_s": round(compute, 4), "call_s": round(call_s, 4),
            "uri": ref["uri"]}


@dataclass
class RoomOutcome:
    """How a room went: per sequence its status, error and stage records (`errors` holds the exceptions,
    in this process only)."""

    scene_id: str
    scene: str
    status: str = "ok"
    error: str | None = None
    sequences: dict[str, dict[str, Any]] = field(default_factory=dict)
    seconds: float = 0.0
    worker_peak_rss_mb: float = 0.0
    errors: dict[str, BaseException] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able outcome (what collection.json holds per room)."""
        return {"scene_id": self.scene_id, "scene": self.scene, "status": self.status, "error": self.error,
                "sequences": self.sequences, "seconds": self.seconds, "worker_peak_rss_mb": self.worker_peak_rss_mb}


def _error(exc: BaseException | str) -> str:
    return exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"


def with_scene_digest(room: RoomJob) -> RoomJob:
    """The room with its scene's sha256 (computed on a local copy, once) unless it has one."""
    return room if room.scene_sha256 else room.with_digest(scene_digest(scene_file(room)))


def run_room(room: RoomJob, call: StageCall, merge_report: bool = False) -> RoomOutcome:
    """Every sequence of `room` through every stage with `call`; the room's outcome (never raises)."""
    t0 = time.perf_counter()
    outcome = RoomOutcome(scene_id=room.scene_id, scene=room.scene)
    failure: BaseException | None = None
    try:
        room = with_scene_digest(room)
    except Exception as exc:  # noqa: BLE001 — any failure is this room's, recorded below
        failure = exc
    preprocessed = False
    for job in room.jobs():
        record: dict[str, Any] = {"status": "ok", "error": None, "stages": {}}
        outcome.sequences[job.sequence_id] = record
        try:
            if failure is not None:
                raise failure
            for stage in STAGES:
                if stage == "preprocess" and preprocessed:
                    continue  # one preprocessing per room, shared by its sequences
                record["stages"][stage] = call(stage, job)
                preprocessed = preprocessed or stage == "preprocess"
        except Exception as exc:  # noqa: BLE001 — a failing room never fails the collection
            record.update(status="failed", error=_error(exc), traceback=traceback.format_exc(limit=8))
            outcome.status = "failed"
            outcome.error = outcome.error or f"{job.sequence_id}: {_error(exc)}"
            outcome.errors[job.sequence_id] = exc
            record_failure(job, exc, merge=merge_report)
    outcome.seconds = round(time.perf_counter() - t0, 4)
    outcome.worker_peak_rss_mb = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return outcome


def digest_is_cheap(room: RoomJob) -> bool:
    """Whether the room's scene digest can be taken here without a download or a region cut: a local file."""
    return "://" not in room.scene and room.region is None


def finished_room(room: RoomJob) -> RoomOutcome | None:
    """The outcome of a room whose every sequence is already in the stores for its current keys (the report
    of the same export key, every sample folder of it present: `result_exists`), without running or
    submitting anything; None when some sequence still has work (or the room has no digest yet and its scene
    is not a local file: that digest would need a download here). A rerun of a finished collection is then
    a read of its reports."""
    if room.store is None or room.out is None or not (room.scene_sha256 or digest_is_cheap(room)):
        return None
    try:
        room = with_scene_digest(room)
        jobs = room.jobs()
        if not all(result_exists("export", job) for job in jobs):
            return None
    except Exception:  # noqa: BLE001 — anything unclear: the room task decides
        return None
    outcome = RoomOutcome(scene_id=room.scene_id, scene=room.scene)
    for n, job in enumerate(jobs):  # preprocessing counts once per room, as `run_room` records it
        stages = {s: {"key": job.keys[s], "cached": True, "compute_s": 0.0, "call_s": 0.0, "uri": "stores"}
                  for s in STAGES if s != "preprocess" or n == 0}
        outcome.sequences[job.sequence_id] = {"status": "ok", "error": None, "stages": stages}
    return outcome


def crashed_room(room: RoomJob, error: str) -> RoomOutcome:
    """The outcome of a room whose task itself died (a killed worker, a memory limit): every sequence's
    report says failed with `error`."""
    outcome = RoomOutcome(scene_id=room.scene_id, scene=room.scene, status="failed", error=error)
    for job in room.jobs():
        record_failure(job, error, merge=False)
        outcome.sequences[job.sequence_id] = {"status": "failed", "error": error, "stages": {}}
    return outcome


class InProcess:
    """A `StageCall` that runs the stage bodies here, one `StageContext` per sequence on a `MemoryStore`,
    sharing the loaded models and the preprocessed scene (what `populate` uses)."""

    def __init__(self, models: PipelineModels, on_sample: SampleCallback | None = None,
                 timings: dict[str, float] | None = None, merge_report: bool = True) -> None:
        self.models, self.on_sample, self.merge_report = models, on_sample, merge_report
        self.timings = dict(timings or {})
        self.contexts: dict[str, StageContext] = {}
        self._scene = None
        self._t0 = time.perf_counter() - sum(self.timings.values())

    def __call__(self, stage: str, job: SequenceJob) -> StageRecord:
        ctx = self.contexts.get(job.sequence_id)
        if ctx is None:
            ctx = StageContext(job, MemoryStore(), models_=self.models, scene_=self._scene, on_sample=self.on_sample,
                               timings=dict(self.timings), started_at=self._t0, merge_report=self.merge_report)
            self.contexts[job.sequence_id] = ctx
        t = time.perf_counter()
        ref = run_stage(stage, ctx)
        if stage == "preprocess":
            self._scene = ctx.scene_
            self.timings["preprocess"] = ctx.timings["preprocess"]
        return stage_record(ref, False, time.perf_counter() - t)
