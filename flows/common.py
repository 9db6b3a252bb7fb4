"""What the flows share: turning flow parameters into a `CollectionRequest`, fanning its rooms out on the
running flow's task runner (the room task of `tasks.room`), the run summary and the flow's final state.

`populate_collection`, `reprocess_after_retraining` and `generate_dataset` are this fan-out with
different inputs and different reports around it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

from prefect.runtime import flow_run
from prefect.states import Completed, Failed, State

from flows.scene_root import scenes_under_root
from scenemotion.anchors.actions import ANCHOR_ACTIONS, check_actions
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig, with_overrides
from scenemotion.errors import ConfigError
from scenemotion.geometry.cache import default_cache_root
from scenemotion.ids import STAGES
from scenemotion.io.atomic import write_json_atomic
from scenemotion.pipeline.collection import SceneEntry, discover_scenes
from scenemotion.pipeline.models import checkpoint_digests
from scenemotion.pipeline.report import merge_reports
from scenemotion.pipeline.request import CollectionRequest, RoomJob
from scenemotion.pipeline.runner import crashed_room
from tasks import state_dir
from tasks.room import room_task

SUMMARY_FORMAT = "scenemotion.collection-run/1"


def parse_sequences(actions: Sequence[str] | str) -> list[tuple[str, ...]]:
    """["sit,lie,stand", "sit,stand"] (or one such string) → [("sit", "lie", "stand"), ("sit", "stand")]."""
    items = [actions] if isinstance(actions, str) else list(actions)
    seqs = [tuple(a.strip() for a in s.split(",") if a.strip()) if isinstance(s, str) else tuple(s) for s in items]
    if not seqs or not all(seqs):
        raise ConfigError(f"actions {actions!r}: give at least one comma-separated sequence, e.g. sit,lie,stand")
    return seqs


def populate_config(overrides: dict[str, Any] | None = None, checkpoints: str | None = None) -> PopulateConfig:
    """The default populate config with JSON overrides (flow parameters) and a checkpoint folder."""
    config = with_overrides(DEFAULT_POPULATE, overrides, "config")
    return config.with_checkpoints(str(checkpoints)) if checkpoints else config


def collection_request(scenes: Sequence[str] | Sequence[SceneEntry], actions: Sequence[str] | str, samples: int,
                       seed: int, out: str, cache: str | None, config: PopulateConfig,
                       up: str = "z", scene_root: str | None = None) -> CollectionRequest:
    """The request of a collection run from flow parameters, checked before any room or cluster starts:
    the scenes found (each under `scene_root` when one is given, `flows.scene_root`), the sequences'
    actions known, at least one sample, every checkpoint's sha256."""
    given = [s for s in scenes if isinstance(s, SceneEntry)]
    if scene_root:
        scenes_under_root([s.path if isinstance(s, SceneEntry) else str(s) for s in scenes], scene_root)
    entries = given if len(given) == len(scenes) else discover_scenes([str(s) for s in scenes], up=up)
    if scene_root:  # what folders, globs and manifests led to (a symlink inside the root, a manifest's entries)
        scenes_under_root([e.path for e in entries], scene_root)
    sequences = parse_sequences(actions)
    if samples < 1:
        raise ConfigError(f"samples={samples}: ask for at least 1 sample per sequence")
    for seq in sequences:
        check_actions(seq, tuple(ANCHOR_ACTIONS))
    return CollectionRequest(scenes=tuple(entries), sequences=tuple(sequences), samples=int(samples), seed=int(seed),
                             config=config, checkpoints=checkpoint_digests(config), out=str(Path(out).resolve()),
                             cache=cache or default_cache_root(), scratch=str(state_dir() / "scratch"))


def start_workers() -> float:
    """Start the running flow's Dask cluster now (prefect_dask starts it on the first submit); seconds taken."""
    from prefect.context import get_run_context

    t = time.perf_counter()
    runner = get_run_context().task_runner
    if hasattr(runner, "client"):
        runner.client.wait_for_workers(1)
    return time.perf_counter() - t


def _size(path: str) -> int:
    """Bytes of a local scene file (a rough measure of its work); 0 for remote or missing ones."""
    try:
        return Path(path).stat().st_size
    except OSError:
        return 0


def fan_out(request: CollectionRequest, rooms: Sequence[RoomJob] | None = None) -> dict[str, Any]:
    """Run every room of `request` (or the given `rooms`, e.g. with their digests computed) as room tasks on
    the running flow's task runner; the run summary, also written to `<out>/collection.json`.

    `startup_s` is the Dask cluster's start (workers importing the library), `seconds` the work after it."""
    rooms = list(rooms) if rooms is not None else request.rooms()
    out_dir = Path(request.out)
    startup = start_workers()  # after the request's checks: bad arguments fail before any cluster starts
    t0 = time.perf_counter()
    # largest rooms first: the last worker to finish then holds a small room, not a big one
    order = sorted(range(len(rooms)), key=lambda i: -_size(rooms[i].scene))
    futures = room_task.map([rooms[i] for i in order])
    done: dict[int, dict[str, Any]] = {}
    for i, f in zip(order, futures):
        f.wait()
        state = f.state
        if state.is_completed():
            done[i] = state.result()
        else:  # the room task itself died (a killed worker, memory limit): the room failed, the others count
            done[i] = crashed_room(rooms[i], f"room task {state.name}: {state.message}").to_dict()
    outcomes = [done[i] for i in range(len(rooms))]
    merge_reports(out_dir)
    stages = {s: {"cached": 0, "computed": 0} for s in STAGES}
    for o in outcomes:
        for seq in o["sequences"].values():
            for stage, rec in seq["stages"].items():
                stages[stage]["cached" if rec["cached"] else "computed"] += 1
    failures = {o["scene_id"]: o["error"] for o in outcomes if o["status"] != "ok"}
    summary = {"format": SUMMARY_FORMAT, "flow_run": flow_run.get_name(), "flow_run_id": str(flow_run.get_id()),
               "scenes": len(outcomes), "failed": len(failures), "failures": failures, "stages": stages,
               "checkpoints": request.checkpoints, "config_digest": request.config.digest(),
               "startup_s": round(startup, 3), "seconds": round(time.perf_counter() - t0, 3),
               "rooms": {o["scene_id"]: o for o in outcomes}}
    write_json_atomic(out_dir / "collection.json", summary)
    return summary


def final_state(summary: dict[str, Any], what: str = "rooms") -> State:
    """Completed, or Failed saying how many rooms failed (the summary is the state's data either way)."""
    n, bad = summary["scenes"], summary["failed"]
    if bad:
        names = ", ".join(sorted(summary["failures"])[:5])
        return Failed(message=f"{bad} of {n} {what} failed ({names}); see collection.json", data=summary)
    return Completed(message=f"{n} {what} populated", data=summary)


def read_summary(path: Path, state: State) -> dict[str, Any]:
    """The run summary the flow of `state` wrote to `path`; a stub with the state's message when it wrote
    none (it crashed before the end, or the file is another run's)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        doc = {}
    if doc.get("flow_run_id") != str(state.state_details.flow_run_id):
        return {"format": SUMMARY_FORMAT, "scenes": 0, "failed": 0, "error": state.message, "stages": {}}
    return doc
