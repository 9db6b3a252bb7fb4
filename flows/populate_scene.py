"""`populate_scene`: one room, every stage as a cached Prefect task (the same work as `scenemotion populate`,
observable in Prefect). Runs on the default task runner and Prefect's ephemeral API: nothing to start."""

from __future__ import annotations

from typing import Any

from prefect import flow
from prefect.states import Completed, Failed, State

from flows.common import collection_request, populate_config
from flows.scene_root import configured_root
from scenemotion.errors import ConfigError
from scenemotion.pipeline.runner import run_room
from tasks.room import call_stage_task


@flow(name="populate-scene", log_prints=True)
def populate_scene(scene: str, actions: list[str] = ["sit,lie,stand"], samples: int = 1,  # noqa: B006
                   seed: int = 0, out: str = "out", cache: str | None = None, config: dict[str, Any] | None = None,
                   checkpoints: str | None = None, up: str = "z", scene_root: str | None = None) -> State:
    """Populate one scene file with every action sequence; Completed with the room's outcome, or Failed. With a
    `scene_root` (or `$SCENEMOTION_SCENE_ROOT`) only a scene under it is accepted."""
    request = collection_request([scene], actions, samples, seed, out, cache, populate_config(config, checkpoints), up,
                                 configured_root(scene_root))
    if len(request.scenes) != 1:
        raise ConfigError(f"populate_scene: {scene!r} names {len(request.scenes)} scenes; use populate_collection")
    outcome = run_room(request.rooms()[0], call_stage_task).to_dict()
    if outcome["status"] != "ok":
        return Failed(message=f"{outcome['scene_id']} failed: {outcome['error']}", data=outcome)
    return Completed(message=f"{outcome['scene_id']} populated", data=outcome)
