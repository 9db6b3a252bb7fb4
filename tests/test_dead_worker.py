"""A Dask worker killed (SIGKILL) while it populates a room, on a real LocalCluster and a real Prefect server:
the room is run again on a worker, finished rooms are not run again, the flow completes, and
collection.json records the retry."""

from __future__ import annotations

import datetime
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest

from scenemotion.datasets.rooms import make_room

from conftest import SAMPLE_SCENES

flows_collection = pytest.importorskip("flows.collection")
distributed = pytest.importorskip("distributed")
from flows.runtime import WORKER_ENV  # noqa: E402

OVERRIDES = {"optim": {"iterations": 10}, "preview": False, "glb": False}
STAGE_NAMES = ("preprocess", "anchors", "planning", "completion", "optimisation", "export")


def _rooms_completed(since: datetime.datetime, prefix: str = "room · ") -> list[str]:
    """The rooms whose room task run, started after `since`, the Prefect API has as Completed now."""
    from prefect import get_client
    from prefect.client.schemas.filters import (
        TaskRunFilter,
        TaskRunFilterName,
        TaskRunFilterStartTime,
        TaskRunFilterState,
        TaskRunFilterStateName,
    )

    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(task_run_filter=TaskRunFilter(
            name=TaskRunFilterName(like_=prefix), start_time=TaskRunFilterStartTime(after_=since),
            state=TaskRunFilterState(name=TaskRunFilterStateName(any_=["Completed"]))))
    return sorted(r.name.removeprefix(prefix) for r in runs if r.name.startswith(prefix))


def _stage_runs_per_room(rooms: list[str], flow_run_id: str) -> dict[str, int]:
    """How many stage task runs (`<stage> · <room> · <sequence>`) of the flow run the Prefect API holds per room."""
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId, TaskRunFilter, TaskRunFilterName

    counts = {}
    with get_client(sync_client=True) as client:
        for room in rooms:
            runs = client.read_task_runs(task_run_filter=TaskRunFilter(name=TaskRunFilterName(like_=f" · {room} · ")),
                                         flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[flow_run_id])))
            counts[room] = sum(1 for r in runs if r.name.split(" · ")[:2] in ([s, room] for s in STAGE_NAMES))
    return counts


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_worker_killed_mid_room_retries_that_room_only_and_the_flow_completes(prefect_server, tmp_path) -> None:
    folder = tmp_path / "rooms"
    folder.mkdir()
    for name in ("bedroom_0", "living_0"):
        for suffix in (".ply", ".labels.json"):
            shutil.copy(SAMPLE_SCENES / f"{name}{suffix}", folder / f"{name}{suffix}")
    scenes = [folder / "bedroom_0.ply", folder / "living_0.ply"]
    scenes += [make_room(kind, 40 + i, folder).mesh for i, kind in enumerate(("office", "dining", "bedroom"))]
    env = {**WORKER_ENV, **{k: v for k, v in os.environ.items() if k.startswith(("PREFECT_", "SCENEMOTION_"))}}
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="4GiB",
                                       env=env, preload=["flows.worker"], dashboard_address=None)
    client = distributed.Client(cluster)
    out, cache = tmp_path / "out", tmp_path / "cache"
    result: dict = {}

    def run() -> None:
        result["state"], result["summary"] = flows_collection.run_collection(
            scenes, ["sit,stand"], samples=1, seed=5, out=str(out), cache=str(cache),
            dask_address=cluster.scheduler_address, config=OVERRIDES)

    since = datetime.datetime.now(datetime.timezone.utc)
    thread = threading.Thread(target=run)
    try:
        thread.start()
        killed, finished_before = None, []
        deadline = time.monotonic() + 300
        while killed is None and time.monotonic() < deadline and thread.is_alive():
            busy = [w for w, keys in client.processing().items() if keys]
            finished_before = _rooms_completed(since) if len(busy) == 2 else []
            if finished_before and len(busy) == 2:  # a room done, both workers inside a room
                pids = client.run(os.getpid, workers=[busy[0]])
                killed = pids[busy[0]]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.2)
        assert killed is not None, "no moment with a finished room and two busy workers"
        thread.join(timeout=600)
        assert not thread.is_alive()
    finally:
        client.close()
        cluster.close()
    state, summary = result["state"], result["summary"]
    assert state.is_completed(), state.message
    assert summary["scenes"] == 5 and summary["failed"] == 0, summary["failures"]
    assert len(summary["retried"]) >= 1 and all(a >= 2 for a in summary["retried"].values()), summary["retried"]
    for room, attempts in summary["retried"].items():
        assert summary["rooms"][room]["attempts"] == attempts
        assert room not in finished_before  # the room that was running, not one already finished
    counts = _stage_runs_per_room([Path(s).stem for s in scenes], summary["flow_run_id"])
    for room in finished_before:  # finished before the kill: its stages ran once, never again
        assert counts[room] == len(STAGE_NAMES), (room, counts)
    for room in set(counts) - set(summary["retried"]):
        assert counts[room] == len(STAGE_NAMES), (room, counts)
    assert len(list(out.glob("*/sit-stand_seed5/sample_0/motion.npz"))) == 5
