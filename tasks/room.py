"""The room task, the unit of fan-out: `scenemotion.pipeline.runner.run_room` with each stage called as its
Prefect task (nested, in the same worker), so every stage has its own cache entry and state in Prefect.

Before a stage runs, its result files are checked: when they are gone, the task's cache entry is
refreshed instead of returning a stale reference. The room task itself is not cached (its stages are)
and never raises for a bad room: raising would also roll back the cache records of its nested tasks.

Tags: the room task carries `room:<id>` and `actions:<sequence>`; stage tasks only with
`$SCENEMOTION_STAGE_TAGS=1` (`room:`, `stage:`, `actions:` — for a tag concurrency limit on one stage):
Prefect acquires tag concurrency slots with one API call per tagged task run (about 80 ms here, six
stage tasks per room), so a stage is told apart by its task run name, `<stage> · <room> · <sequence>`.
"""

from __future__ import annotations

import os
import time
from typing import Any

from prefect import get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NONE

from scenemotion.pipeline.request import RoomJob, SequenceJob
from scenemotion.pipeline.runner import StageRecord, run_room, stage_record
from scenemotion.pipeline.stages import result_exists
from tasks.artifacts import artifact_key, room_markdown
from tasks.stages import STAGE_TASKS, task_tags


def call_stage_task(stage: str, job: SequenceJob) -> StageRecord:
    """Run `stage` of `job` as its Prefect task; cached when Prefect had it or the stores did."""
    exists = result_exists(stage, job)
    stage_task = STAGE_TASKS[stage] if exists else STAGE_TASKS[stage].with_options(refresh_cache=True)
    if os.environ.get("SCENEMOTION_STAGE_TAGS") == "1":  # e.g. for a tag concurrency limit on one stage
        stage_task = stage_task.with_options(tags=task_tags(stage, job))
    t = time.perf_counter()
    state = stage_task(job, exists, return_state=True)
    ref = state.result()  # re-raises the stage's exception when it failed
    return stage_record(ref, state.name == "Cached" or bool(ref.get("reused")), time.perf_counter() - t)


@task(name="room", task_run_name="room · {room.scene_id}", cache_policy=NONE, retries=0)
def room_task(room: RoomJob) -> dict[str, Any]:
    """Populate every sequence of one room through the stage tasks; the room's outcome (never raises), also
    published as the room's markdown artifact (metrics per sample, failures, where the outputs are)."""
    outcome = run_room(room, call_stage_task).to_dict()
    try:
        create_markdown_artifact(key=artifact_key("room", room.scene_id), markdown=room_markdown(room, outcome),
                                 description=f"{room.scene_id}: {outcome['status']}")
    except Exception as exc:  # noqa: BLE001 — the artifact is a view; the reports are the record
        get_run_logger().warning("the artifact of room %s could not be written: %s", room.scene_id, exc)
    return outcome
