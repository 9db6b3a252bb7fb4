"""`populate_scene`: one room, every stage as a cached Prefect task (the same work as `scenemotion populate`,
observable in Prefect). Runs on the default task runner and Prefect's ephemeral API: nothing to start."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow
from prefect.states import Completed, Failed, State

from flows.collection import default_cache, parse_sequences, populate_config
from flows.room import run_room
from scenemotion.errors import ConfigError
from scenemotion.pipeline.collection import discover_scenes
from scenemotion.pipeline.models import checkpoint_digests
from tasks import state_dir


@flow(name="populate-scene", log_prints=True)
def populate_scene(scene: str, actions: list[str] = ["sit,lie,stand"], samples: int = 1,  # noqa: B006
                   seed: int = 0, out: str = "out", cache: str | None = None, config: dict[str, Any] | None = None,
                   checkpoints: str | None = None, up: str = "z") -> State:
    """Populate one scene file with every action sequence; Completed with the room's outcome, or Failed."""
    entries = discover_scenes([scene], up=up)
    if len(entries) != 1:
        raise ConfigError(f"populate_scene: {scene!r} names {len(entries)} scenes; use populate_collection")
    cfg = populate_config(config, checkpoints)
    outcome = run_room(entries[0], parse_sequences(actions), samples, seed, cfg, cache or default_cache(),
                       str(Path(out).resolve()), str(state_dir() / "scratch"), checkpoint_digests(cfg))
    if outcome["status"] != "ok":
        return Failed(message=f"{entries[0].scene_id} failed: {outcome['error']}", data=outcome)
    return Completed(message=f"{entries[0].scene_id} populated", data=outcome)
