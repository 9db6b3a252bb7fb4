"""What the flows share: turning flow parameters into a `CollectionRequest`, fanning its rooms out on the
running flow's task runner (the room task of `tasks.room`), the run summary and the flow's final state.

`populate_collection`, `reprocess_after_retraining` and `generate_dataset` are this fan-out with
different inputs and different reports around it.
"""

from __future__ import annotations

import json
import os
import queue
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from prefect import get_run_logger
from prefect.runtime import flow_run
from prefect.states import Completed, Failed, State

from flows.scene_root import scenes_under_root
from scenemotion.anchors.actions import ANCHOR_ACTIONS, check_actions
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig, with_overrides
from scenemotion.errors import ConfigError
from scenemotion.geometry.cache import default_cache_root
from scenemotion.ids import STAGES
from scenemotion.io.atomic import write_json_atomic
from scenemotion.io.publish import Publisher, is_remote, local_folder, state_mirror
from scenemotion.pipeline.collection import SceneEntry, discover_scenes
from scenemotion.pipeline.models import checkpoint_digests
from scenemotion.pipeline.report import merge_reports, merge_store_reports
from scenemotion.pipeline.request import CollectionRequest, RoomJob
from scenemotion.pipeline.runner import (
    RoomOutcome,
    crashed_room,
    digest_is_cheap,
    finished_room,
    with_scene_digest,
)
from tasks import state_dir
from tasks.artifacts import artifact_key, collection_markdown, summary_text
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
    if is_remote(out):
        Publisher(out)  # an unknown protocol or a missing store package: one line now, not in every room
    return CollectionRequest(scenes=tuple(entries), sequences=tuple(sequences), samples=int(samples), seed=int(seed),
                             config=config, checkpoints=checkpoint_digests(config), out=output_root(out),
                             cache=cache or default_cache_root(), scratch=str(state_dir() / "scratch"))


def output_root(out: str) -> str:
    """`out` as the runs keep it: an absolute folder, or an output store URI as given (`io.publish`)."""
    return str(out).rstrip("/") if is_remote(out) else str(local_folder(out).resolve())


def local_output(out: str) -> Path:
    """Where this machine finds the outputs of `out`: the folder, or the local mirror of the output store."""
    return state_mirror(str(out)) if is_remote(out) else local_folder(out)


def store_files(request: CollectionRequest) -> set[str] | None:
    """The files of the request's output store (relative keys), None when the outputs are a local folder."""
    return set(Publisher(request.publish).files()) if request.publish else None


def publish_root_files(request: CollectionRequest, names: Sequence[str]) -> None:
    """Publish files written at the root of the local outputs (summary, merged report, page) to the store."""
    if request.publish:
        Publisher(request.publish).put_files(request.local_out, names)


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


def max_in_flight() -> int:
    """How many room task runs may be submitted and not finished at once: `$SCENEMOTION_MAX_IN_FLIGHT`, else
    twice the Dask worker threads connected now (each busy, one queued behind it), at least 2. Submitting
    thousands at once makes thousands of Pending task runs in the API and futures in the scheduler. Asked
    again before each submission, so workers that join later (Slurm jobs leaving the queue, a scaled
    deployment, an adaptive cluster) get rooms."""
    raw = os.environ.get("SCENEMOTION_MAX_IN_FLIGHT")
    if raw:
        try:
            return max(1, int(raw))
        except ValueError:
            raise ConfigError(f"SCENEMOTION_MAX_IN_FLIGHT={raw!r}: give a whole number of rooms, e.g. 8") from None
    client = _dask_client()
    if client is None:
        return 2
    try:
        threads = sum(int(n) for n in client.nthreads().values())
    except Exception:  # noqa: BLE001 — a scheduler that does not answer now: keep going with the least
        threads = 1
    return max(2, 2 * threads)


def _dask_client() -> Any:
    """The running flow's Dask client, or None when its task runner is not Dask's."""
    from prefect.context import get_run_context

    return getattr(get_run_context().task_runner, "_client", None)


def dask_attempts(futures: Sequence[Any]) -> dict[int, int]:
    """Per future (its index) how many times Dask gave its task to a worker: 1 + the workers that died while
    they held it (the scheduler's `suspicious` count: running it, or holding it queued behind the room they
    ran); empty when the task runner is not Dask's."""
    client = _dask_client()
    keys = {i: getattr(getattr(f, "wrapped_future", None), "key", None) for i, f in enumerate(futures)}
    keys = {i: k for i, k in keys.items() if k is not None}
    if client is None or not keys:
        return {}

    def suspicious(dask_scheduler: Any, wanted: list[str]) -> dict[str, int]:
        return {k: int(dask_scheduler.tasks[k].suspicious) for k in wanted if k in dask_scheduler.tasks}

    try:
        found = client.run_on_scheduler(suspicious, wanted=list(keys.values()))
    except Exception:  # noqa: BLE001 — a record only; the room's result is what counts
        return {}
    return {i: 1 + found.get(k, 0) for i, k in keys.items()}


def room_tags(room: RoomJob) -> set[str]:
    """Tags of a room task run: its room and action sequences (filters in the Prefect UI)."""
    return {f"room:{room.scene_id}", *(f"actions:{'-'.join(seq)}" for seq in room.sequences)}


@dataclass
class RoomsRun:
    """What `run_rooms` did: every room's outcome (in order), the rooms Dask gave to more than one worker
    (index → attempts), the rooms found finished and not submitted, the most room task runs in flight at
    once and the largest window it allowed."""

    outcomes: list[dict[str, Any]]
    retried: dict[int, int]
    skipped: int
    most_in_flight: int
    window: int


def _digested(room: RoomJob) -> RoomJob:
    """The room with its scene's sha256 when the scene is a local file (hashed once, here, not again in the
    room task); as it is otherwise, or when the file cannot be read (the room task then reports it)."""
    if room.scene_sha256 or not digest_is_cheap(room):
        return room
    try:
        return with_scene_digest(room)
    except Exception:  # noqa: BLE001 — the room task records this room's failure
        return room


def run_rooms(rooms: Sequence[RoomJob], window: Callable[[], int],
              finished: Callable[[RoomJob], RoomOutcome | None] | None = finished_room) -> RoomsRun:
    """Every room as a room task, at most `window()` submitted and unfinished at once; every result that is
    done is taken (and its Dask future released) before more rooms are submitted, so a worker that dies
    later holds no finished room to recompute. A room that `finished` says is done in the stores is not
    submitted (checked as its turn comes, so the workers start at once)."""
    # largest rooms first: the last worker to finish then holds a small room, not a big one
    order = sorted(range(len(rooms)), key=lambda i: -_size(rooms[i].scene))
    ready: queue.Queue[int] = queue.Queue()
    inflight: dict[int, Any] = {}
    done: dict[int, dict[str, Any]] = {}
    retried: dict[int, int] = {}
    most = skipped = nxt = widest = 0
    while len(done) < len(rooms):
        limit = window() if nxt < len(order) else 0
        widest = max(widest, limit)
        while nxt < len(order) and len(inflight) < limit:
            i = order[nxt]
            nxt += 1
            room = _digested(rooms[i]) if finished is not None else rooms[i]
            known = finished(room) if finished is not None else None
            if known is not None:
                done[i], skipped = known.to_dict(), skipped + 1
                continue
            future = room_task.with_options(tags=room_tags(room)).submit(room)
            inflight[i] = future
            future.add_done_callback(lambda _f, i=i: ready.put(i))
            most = max(most, len(inflight))
        if not inflight:
            continue
        batch = [ready.get()]
        while not ready.empty():  # everything done by now, taken and released before any refill
            batch.append(ready.get())
        futures = [inflight.pop(i) for i in batch]
        for f in futures:
            f.wait()
        attempts = dask_attempts(futures)
        for j, (i, future) in enumerate(zip(batch, futures)):
            if attempts.get(j, 1) > 1:
                retried[i] = attempts[j]
            state = future.state
            if state.is_completed():
                done[i] = state.result()
            else:  # the room task itself died (a killed worker, memory limit): the room failed, the others count
                done[i] = crashed_room(rooms[i], f"room task {state.name}: {state.message}").to_dict()
            wrapped = getattr(future, "wrapped_future", None)
            if wrapped is not None:
                wrapped.release()
    return RoomsRun([done[i] for i in range(len(rooms))], retried, skipped, most, widest)


def fan_out(request: CollectionRequest, rooms: Sequence[RoomJob] | None = None) -> dict[str, Any]:
    """Run every room of `request` (or the given `rooms`, e.g. with their digests computed) as room tasks on
    the running flow's task runner, a bounded number at a time (`max_in_flight`); the run summary, also
    written to `<out>/collection.json`, logged as a table and published as the collection's artifact.

    `startup_s` is the Dask cluster's start (workers importing the library), `seconds` the work after it."""
    rooms = list(rooms) if rooms is not None else request.rooms()
    out_dir = request.local_out
    startup = start_workers()  # after the request's checks: bad arguments fail before any cluster starts
    t0 = time.perf_counter()
    resubmit = os.environ.get("SCENEMOTION_RESUBMIT_FINISHED") == "1"
    run = run_rooms(rooms, max_in_flight, None if resubmit else finished_room)
    outcomes, retried = run.outcomes, run.retried
    if run.skipped:
        get_run_logger().info("%d of %d rooms were finished in the stores for their current keys: not submitted",
                              run.skipped, len(rooms))
    if request.publish:
        merge_store_reports(request.publish, out_dir)
    else:
        merge_reports(out_dir)
    stages = {s: {"cached": 0, "computed": 0} for s in STAGES}
    for o in outcomes:
        for seq in o["sequences"].values():
            for stage, rec in seq["stages"].items():
                stages[stage]["cached" if rec["cached"] else "computed"] += 1
    for i, attempts in retried.items():
        outcomes[i]["attempts"] = attempts
    failures = {o["scene_id"]: o["error"] for o in outcomes if o["status"] != "ok"}
    summary = {"format": SUMMARY_FORMAT, "flow_run": flow_run.get_name(), "flow_run_id": str(flow_run.get_id()),
               "scenes": len(outcomes), "failed": len(failures), "failures": failures, "stages": stages,
               "retried": {outcomes[i]["scene_id"]: a for i, a in sorted(retried.items())},
               "finished_before": run.skipped, "max_in_flight": run.most_in_flight, "window": run.window,
               "checkpoints": request.checkpoints, "config_digest": request.config.digest(),
               "startup_s": round(startup, 3), "seconds": round(time.perf_counter() - t0, 3),
               "rooms": {o["scene_id"]: o for o in outcomes}}
    write_json_atomic(out_dir / "collection.json", summary)
    publish_root_files(request, ["collection.json"])
    publish_summary(summary, request.out)
    return summary


def publish_summary(summary: dict[str, Any], out: str) -> None:
    """Log the run summary as a table and publish it as the collection's markdown artifact."""
    from prefect.artifacts import create_markdown_artifact

    logger = get_run_logger()
    logger.info("collection summary\n%s", summary_text(summary))
    try:
        create_markdown_artifact(key=artifact_key("collection", out.rstrip("/").rsplit("/", 1)[-1] or "out"),
                                 markdown=collection_markdown(summary, out),
                                 description=f"{summary['scenes']} rooms into {out}")
    except Exception as exc:  # noqa: BLE001 — the artifact is a view; collection.json is the record
        logger.warning("the collection artifact could not be written: %s", exc)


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
