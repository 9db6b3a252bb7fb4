"""A collection of 20 generated rooms on a Prefect server whose database is a real PostgreSQL 15 (the
deployment's database, not the SQLite file of the other tests), on a Dask LocalCluster of 2 workers.

Every room finishes, Prefect's flow and task runs are rows of that PostgreSQL database (queried directly,
after the server that wrote them has stopped), and the rerun finds every room finished in the stores and
submits none of them.
Skipped only where PostgreSQL cannot run (`tests/postgres.py`). Marked slow (about 75 s: 20 rooms, a server,
a database and a cluster started); CI runs it with `make test-slow`.
"""

from __future__ import annotations

import contextlib
import re
import signal
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from postgres import postgres_available, postgres_server, query

from scenemotion.datasets.rooms import make_room

flows_collection = pytest.importorskip("flows.collection")

pytestmark = pytest.mark.slow

KINDS = ("office", "dining", "bedroom", "living")
SEEDS = range(300, 320)
ACTIONS = ["stand"]
#: a cheap room (~1.5 s of compute here): a coarse SDF grid, 5 optimisation steps, no preview, glTF or BVH
OVERRIDES = {"optim": {"iterations": 5}, "preview": False, "glb": False, "bvh": False, "preprocess": {"voxel_m": 0.1}}
STAGE_NAMES = ("preprocess", "anchors", "planning", "completion", "optimisation", "export")
#: seconds Prefect's server may take to write the task runs it was sent as events before it stopped
RECORD_TIMEOUT_S = 30.0


@pytest.fixture(scope="module")
def postgres_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real PostgreSQL 15 server with an empty `prefect` database, for this module."""
    reason = postgres_available()
    if reason:
        pytest.skip(reason)
    with postgres_server(tmp_path_factory.mktemp("postgres")) as url:
        yield url


@pytest.fixture(scope="module")
def on_postgres(postgres_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The environment under which `run_collection` starts its own Prefect server on `postgres_url`: a fresh
    state folder (so no server another test kept, recorded there, is reused) and no `$PREFECT_API_URL`."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PREFECT_API_DATABASE_CONNECTION_URL", postgres_url)
        mp.setenv("SCENEMOTION_STATE", str(tmp_path_factory.mktemp("postgres_state")))
        mp.delenv("PREFECT_API_URL", raising=False)
        yield postgres_url


@pytest.fixture(scope="module")
def runs(on_postgres: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The first collection of the 20 rooms and its rerun on the same out and cache folders. The first run
    starts its server (on PostgreSQL) and keeps it, the rerun reuses it, and it runs on while the tests
    read the database (it records task runs from events, a moment after they ran); stopped at the end."""
    folder = tmp_path_factory.mktemp("postgres_rooms")
    rooms = [make_room(KINDS[i % len(KINDS)], seed, folder).mesh for i, seed in enumerate(SEEDS)]
    out, cache = tmp_path_factory.mktemp("postgres_out"), tmp_path_factory.mktemp("postgres_cache")
    done, servers = [], []
    try:
        for _ in range(2):
            done.append(flows_collection.run_collection(rooms, ACTIONS, samples=1, seed=0, out=str(out),
                                                        cache=str(cache), workers=2, config=OVERRIDES,
                                                        keep_server=True, on_server=servers.append))
        yield {"rooms": rooms, "first": done[0], "rerun": done[1], "url": on_postgres}
    finally:
        import psutil

        from flows.runtime import drain_prefect_queues

        drain_prefect_queues()  # what this process still queues for the kept server, before it goes away
        for pid in {srv.pid for srv in servers if srv.pid}:  # before PostgreSQL stops under it
            with contextlib.suppress(psutil.NoSuchProcess):
                proc = psutil.Process(pid)
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except psutil.TimeoutExpired:
                    proc.kill()


def _task_runs(url: str, flow_run_id: str, expected: int) -> list[tuple[str, str]]:
    """(name, state) of the task runs PostgreSQL holds for `flow_run_id`, once it holds `expected` of them
    (Prefect records task runs from events, a moment after they ran) or the timeout passed."""
    deadline = time.monotonic() + RECORD_TIMEOUT_S
    while True:
        rows = query(url, "SELECT name, state_name FROM task_run WHERE flow_run_id = $1", uuid.UUID(flow_run_id))
        if len(rows) >= expected or time.monotonic() > deadline:
            return [(str(name), str(state)) for name, state in rows]
        time.sleep(0.5)


def _task(name: str) -> str:
    """The task a task run name is of: its first word ("room · office_300", "preprocess · office_300 · ...")."""
    return re.split(r"\W", name, maxsplit=1)[0]


def test_every_room_finishes_on_a_postgres_backed_server(runs: dict[str, Any]) -> None:
    state, summary = runs["first"]
    assert state.is_completed(), state.message
    assert summary["scenes"] == len(SEEDS) and summary["failed"] == 0 and summary["failures"] == {}
    assert set(summary["rooms"]) == {room.stem for room in runs["rooms"]}
    assert summary["stages"] == {s: {"cached": 0, "computed": len(SEEDS)} for s in STAGE_NAMES}


def test_prefect_wrote_its_flow_and_task_runs_to_postgres(runs: dict[str, Any]) -> None:
    url = runs["url"]
    (_, first), (_, rerun) = runs["first"], runs["rerun"]
    flows = {str(i): name for i, name in query(url, "SELECT id, name FROM flow_run")}
    assert set(flows) == {first["flow_run_id"], rerun["flow_run_id"]}
    assert flows[first["flow_run_id"]] == first["flow_run"]
    expected = len(SEEDS) * (1 + len(STAGE_NAMES))  # each room task and its six stage tasks
    rows = _task_runs(url, first["flow_run_id"], expected)
    assert len(rows) == expected
    room_runs = [name for name, _ in rows if _task(name) == "room"]
    for room in runs["rooms"]:  # one room task run per room, named for it
        assert sum(room.stem in name for name in room_runs) == 1, (room.stem, room_runs)
    assert sorted(_task(name) for name, _ in rows if _task(name) != "room") == sorted(STAGE_NAMES * len(SEEDS))
    assert {state for _, state in rows} == {"Completed"}


def test_a_rerun_submits_no_finished_room_and_reports_every_stage_cached(runs: dict[str, Any]) -> None:
    """Rooms finished in the stores for their current keys are not submitted again (at 1,000 rooms, seven
    Cached task runs per room would cost more than the rerun's reading of the reports)."""
    state, summary = runs["rerun"]
    assert state.is_completed(), state.message
    assert summary["scenes"] == len(SEEDS) and summary["failed"] == 0
    assert summary["finished_before"] == len(SEEDS) and summary["max_in_flight"] == 0
    assert summary["stages"] == {s: {"cached": len(SEEDS), "computed": 0} for s in STAGE_NAMES}
    time.sleep(2.0)  # anything the server was sent is written by now
    rows = query(runs["url"], "SELECT name FROM task_run WHERE flow_run_id = $1", uuid.UUID(summary["flow_run_id"]))
    assert rows == []
