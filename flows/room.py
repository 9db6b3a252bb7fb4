"""One room, the unit of fan-out: every action sequence of the room through the stage tasks.

`run_room` never raises for a bad room: a failing stage is written into the room's report
(`<out>/<scene>/<sequence>/report.json`, status "failed", with the error) and returned in the outcome,
so the other rooms of a collection finish. Before a stage runs, its result files are checked: when
they are gone, the task's cache entry is refreshed instead of returning a stale reference.
"""

from __future__ import annotations

import resource
import time
import traceback
from pathlib import Path
from typing import Any, Sequence

from prefect import task
from prefect.cache_policies import NONE

import tasks.anchors
import tasks.completion
import tasks.export
import tasks.optimisation
import tasks.planning
import tasks.preprocess
from scenemotion.config import PopulateConfig
from scenemotion.geometry.scene import scene_digest
from scenemotion.pipeline import sequence
from scenemotion.pipeline.artifacts import local_copy
from scenemotion.pipeline.collection import SceneEntry
from scenemotion.pipeline.jobs import STAGES, SequenceJob, stage_keys
from scenemotion.pipeline.outputs import write_sequence_report
from scenemotion.pipeline.populate import failed_entry, sequence_base, sequence_id

STAGE_TASKS = {"preprocess": tasks.preprocess.preprocess, "anchors": tasks.anchors.anchors,
               "planning": tasks.planning.planning, "completion": tasks.completion.completion,
               "optimisation": tasks.optimisation.optimisation, "export": tasks.export.export}


def _call_stage(stage: str, job: SequenceJob, keys: dict[str, str], sha: str) -> dict[str, Any]:
    stage_task = STAGE_TASKS[stage]
    if not sequence.result_exists(stage, job, keys, sha):
        stage_task = stage_task.with_options(refresh_cache=True)
    t = time.perf_counter()
    state = stage_task(job, keys, sha, return_state=True)
    ref = state.result()  # re-raises the stage's exception when it failed
    cached = state.name == "Cached" or bool(ref.get("reused"))  # a Prefect cache hit, or found in the stores
    seconds = ref["seconds"]
    compute = 0.0 if cached else float(sum(seconds) if isinstance(seconds, list) else seconds)
    return {"key": keys[stage], "cached": cached, "compute_s": round(compute, 4),
            "call_s": round(time.perf_counter() - t, 4), "uri": ref["uri"]}


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def record_failure(out: str, scene: SceneEntry, actions: Sequence[str], seed: int, n_samples: int,
                   config: PopulateConfig, exc: BaseException) -> None:
    """The sequence's report says "failed" with the error (its earlier outputs, if any, are kept as they are)."""
    base = sequence_base(scene.path, actions, seed, n_samples, config)
    try:
        write_sequence_report(Path(out), scene.scene_id, sequence_id(actions, seed), failed_entry(base, exc),
                              merge=False)
    except Exception:  # noqa: BLE001 — the outcome still carries the error; the report cannot be written
        pass


def crashed_room(scene: SceneEntry, sequences: Sequence[Sequence[str]], n_samples: int, seed: int,
                 config: PopulateConfig, out: str, error: str) -> dict[str, Any]:
    """A room whose task itself failed (a killed worker, …): every sequence's report says failed with
    `error`; returns the room's outcome."""
    for actions in sequences:
        record_failure(out, scene, actions, seed, n_samples, config, RuntimeError(error))
    seqs = {sequence_id(tuple(a), seed): {"status": "failed", "error": error, "stages": {}} for a in sequences}
    return {"scene_id": scene.scene_id, "scene": scene.path, "status": "failed", "error": error, "sequences": seqs,
            "seconds": 0.0}


def run_room(scene: SceneEntry, sequences: Sequence[Sequence[str]], n_samples: int, seed: int,
             config: PopulateConfig, cache: str, out: str, scratch: str,
             checkpoints: dict[str, str]) -> dict[str, Any]:
    """Populate every sequence of one room through the stage tasks; the room's outcome (never raises)."""
    t0 = time.perf_counter()
    outcome: dict[str, Any] = {"scene_id": scene.scene_id, "scene": scene.path, "status": "ok", "error": None,
                               "sequences": {}}
    failure: Exception | None = None
    try:
        config = config.replace(preprocess=config.preprocess.replace(up=scene.up))  # type: ignore[attr-defined]
        sha = scene_digest(local_copy(scene.path, scratch))
    except Exception as exc:  # noqa: BLE001 — any failure is this room's, recorded below
        sha, failure = "", exc
    jobs = [SequenceJob(scene=scene.path, scene_id=scene.scene_id, actions=tuple(a), seed=int(seed),
                        n_samples=int(n_samples), config=config, store=cache, cache=cache, out=str(out),
                        scratch=scratch, checkpoints=dict(checkpoints)) for a in sequences]
    preprocessed: dict[str, Any] | None = None
    for job in jobs:
        record: dict[str, Any] = {"status": "ok", "error": None, "stages": {}}
        outcome["sequences"][job.sequence_id] = record
        try:
            if failure is not None:
                raise failure
            keys = stage_keys(job, sha)
            for stage in STAGES:
                if stage == "preprocess" and preprocessed is not None:
                    continue  # one preprocessing per room, shared by its sequences
                record["stages"][stage] = _call_stage(stage, job, keys, sha)
                if stage == "preprocess":
                    preprocessed = record["stages"][stage]
        except Exception as exc:  # noqa: BLE001 — a failing room never fails the collection
            record.update(status="failed", error=_error(exc), traceback=traceback.format_exc(limit=8))
            outcome.update(status="failed", error=outcome["error"] or f"{job.sequence_id}: {_error(exc)}")
            record_failure(job.out, scene, job.actions, job.seed, job.n_samples, job.config, exc)
    outcome["seconds"] = round(time.perf_counter() - t0, 4)
    outcome["worker_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return outcome


#: the same unit as a task, for fanning rooms out over Dask workers (not cached itself: its stages are)
room_task = task(run_room, name="room", task_run_name="room-{scene.scene_id}", cache_policy=NONE, retries=0)
