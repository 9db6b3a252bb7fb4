"""The six stage tasks of a sequence, one map stage → Prefect task, each a thin wrapper around the stage
body of `scenemotion.pipeline.stages` (the same body `populate` runs) with its cache key and retries.

A task takes the `SequenceJob` only. Its cache key is the stage's content key (`scenemotion.ids.stage_keys`:
scene sha256, config digests, seed, checkpoint sha256s, the key of the stage before) plus the stores it
writes to — never a hash of arrays or of the task's inputs. Results persist; a result already in the
shared stores (`exists`, checked by the caller) is reused even without Prefect's record of it.
"""

from __future__ import annotations

from typing import Any, Callable

from prefect.tasks import Task

from scenemotion.digest import sha256_json
from scenemotion.ids import STAGES
from scenemotion.pipeline.context import StageContext
from scenemotion.pipeline.request import SequenceJob
from scenemotion.pipeline.stages import StageRef, run_stage
from tasks.common import transient_only

#: retries per stage for transient errors (I/O, lost workers); preprocessing and export touch the most files
RETRIES = {"preprocess": 2, "export": 2}


def stage_cache_key(stage: str) -> Callable[[Any, dict[str, Any]], str]:
    def key(_context: Any, parameters: dict[str, Any]) -> str:
        job: SequenceJob = parameters["job"]
        stores = sha256_json([job.room.store, job.room.cache])[:8]
        return f"scenemotion-{stage}-{job.keys[stage]}-{stores}"

    return key


def stage_log_line(stage: str, job: SequenceJob, ref: StageRef) -> str:
    """One line per stage run: where, its content key, its key numbers and seconds (a reused result says so)."""
    seconds = ref.get("seconds", 0.0)
    total = float(sum(seconds) if isinstance(seconds, list) else seconds)
    numbers = ", ".join(f"{k} {v}" for k, v in (ref.get("numbers") or {}).items())
    how = "reused from the stores" if ref.get("reused") and stage != "preprocess" else numbers
    return f"{stage} · {job.scene_id} · {job.sequence_id}: key {ref['key']}; {how}; {total:.2f} s"


def task_tags(stage: str, job: SequenceJob) -> set[str]:
    """Tags of a stage task run: its room, stage and action sequence (filters in the Prefect UI)."""
    return {f"room:{job.scene_id}", f"stage:{stage}", f"actions:{'-'.join(job.actions)}"}


def _body(stage: str) -> Callable[[SequenceJob, bool], StageRef]:
    def run(job: SequenceJob, exists: bool = False) -> StageRef:
        from prefect import get_run_logger

        ref = run_stage(stage, StageContext.for_job(job), exists)
        get_run_logger().info(stage_log_line(stage, job, ref))
        return ref

    run.__name__ = run.__qualname__ = stage
    run.__doc__ = f"The {stage} stage of one sequence (`scenemotion.pipeline.stages.{stage}`)."
    return run


STAGE_TASKS: dict[str, Task] = {
    stage: Task(_body(stage), name=stage, task_run_name=f"{stage} · {{job.room.scene_id}} · {{job.sequence_id}}",
                cache_key_fn=stage_cache_key(stage), persist_result=True,
                retries=RETRIES.get(stage, 1), retry_delay_seconds=2, retry_condition_fn=transient_only)
    for stage in STAGES}
