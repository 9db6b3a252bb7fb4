"""`populate_collection`: scenes × action sequences × samples, one room per unit of work on Dask.

    from flows.collection import run_collection
    run_collection(["rooms/"], [["sit", "lie", "stand"]], samples=2, workers=2, out="out")

`run_collection` is what `scenemotion collection` calls: it finds (or starts) a Prefect API that the
Dask workers can reach, builds the task runner (a LocalCluster of `workers` processes, or the
scheduler at `dask_address`) and runs the flow. Each room's stages are cached tasks, so a rerun after
a crash resumes: finished rooms are cache hits. A failed room is in the report with its error; the
flow's final state is Failed and says how many rooms failed when any did.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from prefect import flow, unmapped
from prefect.runtime import flow_run
from prefect.states import Completed, Failed, State

from flows.room import crashed_room, room_task
from scenemotion.anchors.actions import ANCHOR_ACTIONS, check_actions
from flows.runtime import ApiServer, dask_runner, run_on_dask
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig, with_overrides
from scenemotion.errors import ConfigError
from scenemotion.io.atomic import write_json_atomic
from scenemotion.io.scene_cache import default_cache_root
from scenemotion.pipeline.collection import SceneEntry, discover_scenes
from scenemotion.pipeline.jobs import STAGES
from scenemotion.pipeline.outputs import merge_reports
from scenemotion.pipeline.models import checkpoint_digests
from tasks import state_dir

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


def default_cache() -> str:
    """The cache root when a flow is given none (`$SCENEMOTION_CACHE`, else `~/.cache/scenemotion`)."""
    return default_cache_root()


def _size(path: str) -> int:
    """Bytes of a local scene file (a rough measure of its work); 0 for remote or missing ones."""
    try:
        return Path(path).stat().st_size
    except OSError:
        return 0


def start_workers() -> float:
    """Start the running flow's Dask cluster now (prefect_dask starts it on the first submit); seconds taken."""
    from prefect.context import get_run_context

    t = time.perf_counter()
    runner = get_run_context().task_runner
    if hasattr(runner, "client"):
        runner.client.wait_for_workers(1)
    return time.perf_counter() - t


def populate_rooms(scenes: Sequence[str] | Sequence[SceneEntry], actions: Sequence[str] | str, samples: int, seed: int, out: str,
                   cache: str | None, config: PopulateConfig, up: str = "z") -> dict[str, Any]:
    """Fan the rooms out on the running flow's task runner; the run summary (also in `<out>/collection.json`).

    `startup_s` is the Dask cluster's start (workers importing the library), `seconds` the work after it."""
    given = [s for s in scenes if isinstance(s, SceneEntry)]
    entries = given if len(given) == len(scenes) else discover_scenes([str(s) for s in scenes], up=up)
    sequences = parse_sequences(actions)
    if samples < 1:
        raise ConfigError(f"samples={samples}: ask for at least 1 sample per sequence")
    known = tuple(ANCHOR_ACTIONS)
    for seq in sequences:
        check_actions(seq, known)
    digests = checkpoint_digests(config)
    cache = cache or default_cache()
    out_dir = Path(out).resolve()
    startup = start_workers()  # after the checks: bad arguments fail before any cluster starts
    t0 = time.perf_counter()
    # largest rooms first: the last worker to finish then holds a small room, not a big one
    order = sorted(range(len(entries)), key=lambda i: -_size(entries[i].path))
    futures = room_task.map([entries[i] for i in order], unmapped(sequences), unmapped(samples), unmapped(seed), unmapped(config),
                            unmapped(cache), unmapped(str(out_dir)), unmapped(str(state_dir() / "scratch")),
                            unmapped(digests))
    done = {}
    for i, f in zip(order, futures):
        f.wait()
        state = f.state
        if state.is_completed():
            done[i] = state.result()
        else:  # the room task itself died (a killed worker, memory limit): the room failed, the others count
            error = f"room task {state.name}: {state.message}"
            done[i] = crashed_room(entries[i], sequences, samples, seed, config, str(out_dir), error)
    outcomes = [done[i] for i in range(len(entries))]
    merge_reports(out_dir)
    stages = {s: {"cached": 0, "computed": 0} for s in STAGES}
    for o in outcomes:
        for seq in o["sequences"].values():
            for stage, rec in seq["stages"].items():
                stages[stage]["cached" if rec["cached"] else "computed"] += 1
    failures = {o["scene_id"]: o["error"] for o in outcomes if o["status"] != "ok"}
    summary = {"format": SUMMARY_FORMAT, "flow_run": flow_run.get_name(), "flow_run_id": str(flow_run.get_id()),
               "scenes": len(outcomes),
               "failed": len(failures), "failures": failures, "stages": stages, "checkpoints": digests,
               "config_digest": config.digest(), "startup_s": round(startup, 3),
               "seconds": round(time.perf_counter() - t0, 3),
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


@flow(name="populate-collection", task_runner=dask_runner(), log_prints=True)
def populate_collection(scenes: list[str], actions: list[str] = ["sit,lie,stand"], samples: int = 1,  # noqa: B006
                        seed: int = 0, out: str = "out", cache: str | None = None,
                        config: dict[str, Any] | None = None, checkpoints: str | None = None,
                        up: str = "z") -> State:
    """Populate every scene of `scenes` (files, folders, globs, manifests) with every action sequence."""
    summary = populate_rooms(scenes, actions, samples, seed, out, cache, populate_config(config, checkpoints), up)
    print(f"{summary['scenes'] - summary['failed']} of {summary['scenes']} rooms ok; stages {summary['stages']}")
    return final_state(summary)


def run_collection(scenes: Sequence[str], actions: Sequence[str] | str, samples: int = 1, seed: int = 0,
                   out: str = "out", cache: str | None = None, workers: int | None = None,
                   dask_address: str | None = None, config: dict[str, Any] | None = None,
                   checkpoints: str | None = None, up: str = "z", keep_server: bool = False,
                   on_server: Callable[[ApiServer], None] | None = None) -> tuple[State, dict[str, Any]]:
    """Run `populate_collection` on Dask with a Prefect API the workers reach; (final state, summary)."""
    params = dict(scenes=[str(s) for s in scenes], actions=[a if isinstance(a, str) else ",".join(a)
                                                            for a in ([actions] if isinstance(actions, str) else actions)],
                  samples=samples, seed=seed, out=str(out), cache=cache, config=config, checkpoints=checkpoints, up=up)
    state = run_on_dask(populate_collection, params, workers, dask_address, keep_server, on_server)
    return state, read_summary(Path(out) / "collection.json", state)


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
