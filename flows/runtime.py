"""Where flows run: the Prefect API (an existing one, or a local `prefect server` started on demand) and
the Dask task runner (a LocalCluster, or an existing scheduler).

Dask worker processes cannot use Prefect's ephemeral in-process API — each would try to start its own
and time out — so a run on Dask needs a real server. `api_server()` reuses `$PREFECT_API_URL` when set,
else a server an earlier run kept running (`--keep-server`, recorded in the state folder) when it still
answers, else starts one on 127.0.0.1 (SQLite under the state folder) for the length of the run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from scenemotion.errors import ScenemotionError
from tasks import state_dir

#: environment of every Dask worker process: one BLAS/OpenMP thread each (the cores are the workers')
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


class OrchestrationError(ScenemotionError):
    """The Prefect server or the Dask cluster could not be reached or started."""


@dataclass
class ApiServer:
    """A Prefect API the flow and every worker talk to; `started` when this process started it."""

    url: str
    started: bool = False
    pid: int | None = None

    @property
    def ui(self) -> str:
        return self.url.removesuffix("/api")

    def stop(self) -> None:
        """Stop the server if this process started it (a reused or external one keeps running)."""
        if self.started and self.pid:
            _drain_prefect_queues()
            _terminate_tree(self.pid)
            self.started = False


def _terminate_tree(pid: int, timeout_s: float = 10.0) -> None:
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [*root.children(recursive=True), root]
    except psutil.NoSuchProcess:  # the server's own process is gone: end what it started
        procs = [p for p in psutil.process_iter(["ppid"]) if p.info["ppid"] == pid]
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.terminate()
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()


def _drain_prefect_queues() -> None:
    """Send the logs and events Prefect still queues for the API before the server goes away."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for service in (APILogWorker, EventsWorker):
        with contextlib.suppress(Exception):
            service.drain_all(timeout=5, at_exit=False)


def _record_file() -> Path:
    return state_dir() / "prefect-server.json"


def _healthy(url: str, timeout: float = 2.0) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/health", timeout=timeout) as r:
            return r.status == 200
    except OSError:
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def api_server(keep: bool = False, timeout_s: float = 120.0) -> ApiServer:
    """A Prefect API URL every worker can reach: `$PREFECT_API_URL`, a server kept running by an earlier
    run (`keep`), or a new one on 127.0.0.1.

    A new server without `keep` lives in this process's group, so it goes when the run is killed; with
    `keep` it gets a session of its own, outlives the run and is recorded for the next run to reuse."""
    if os.environ.get("PREFECT_API_URL"):
        url = os.environ["PREFECT_API_URL"].rstrip("/")
        if not _healthy(url, timeout=10.0):
            raise OrchestrationError(f"PREFECT_API_URL={url} does not answer; start that server, or unset "
                                     "PREFECT_API_URL to let scenemotion start a local one")
        return ApiServer(url)
    record = _record_file()
    record.parent.mkdir(parents=True, exist_ok=True)
    with open(record.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two runs starting at once: the second finds the first's server
        if record.exists():
            known = json.loads(record.read_text())
            if _healthy(known["url"]):
                return ApiServer(known["url"], started=False, pid=known.get("pid"))
            record.unlink()
        port = _free_port()
        url = f"http://127.0.0.1:{port}/api"
        with open(state_dir() / "prefect-server.log", "ab") as log:
            env = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
            env.pop("PREFECT_API_URL", None)
            proc = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                                     "--port", str(port)], stdout=log, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=keep)
        deadline = time.monotonic() + timeout_s
        while not _healthy(url):
            if proc.poll() is not None or time.monotonic() > deadline:
                _terminate_tree(proc.pid)
                raise OrchestrationError(f"the local Prefect server did not start within {timeout_s:.0f} s; see "
                                         f"{state_dir() / 'prefect-server.log'}, or set PREFECT_API_URL to a "
                                         "running server")
            time.sleep(0.5)
        if keep:
            record.write_text(json.dumps({"url": url, "pid": proc.pid}))
        return ApiServer(url, started=not keep, pid=proc.pid)


@contextlib.contextmanager
def prefect_api(server: ApiServer) -> Iterator[ApiServer]:
    """Point this process (Prefect settings) and the processes it starts (environment) at `server`."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    old = os.environ.get("PREFECT_API_URL")
    os.environ["PREFECT_API_URL"] = server.url
    try:
        with temporary_settings(updates={PREFECT_API_URL: server.url}):
            yield server
    finally:
        if old is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = old


def dask_runner(workers: int | None = None, address: str | None = None,
                memory_limit: str = "4GiB") -> Any:
    """A DaskTaskRunner: on the scheduler at `address`, else a LocalCluster of `workers` processes, one
    thread each (one room at a time per worker). `$SCENEMOTION_DASK_ADDRESS` / `$SCENEMOTION_DASK_WORKERS`
    are the defaults, so a deployment picks its cluster through its environment; `$SCENEMOTION_PIN_WORKERS=1`
    pins each local worker to one core (`flows.worker`)."""
    from prefect_dask import DaskTaskRunner

    address = address or os.environ.get("SCENEMOTION_DASK_ADDRESS") or None
    if address:
        return DaskTaskRunner(address=address)
    n = int(workers if workers is not None else os.environ.get("SCENEMOTION_DASK_WORKERS", "2"))
    if n < 1:
        raise OrchestrationError(f"--workers {n}: give at least 1 Dask worker")
    env = {**WORKER_ENV, **{k: v for k, v in os.environ.items() if k.startswith(("PREFECT_", "SCENEMOTION_"))}}
    return DaskTaskRunner(cluster_class="distributed.LocalCluster",
                          cluster_kwargs={"n_workers": n, "threads_per_worker": 1, "processes": True,
                                          "memory_limit": memory_limit, "env": env,
                                          # import the library while the cluster starts, not in the first
                                          # room of every worker; optionally one core per worker
                                          "preload": ["flows.worker"],
                                          "dashboard_address": None})


def run_on_dask(flow: Any, params: dict[str, Any], workers: int | None = None, address: str | None = None,
                keep_server: bool = False, on_server: Callable[[ApiServer], None] | None = None) -> Any:
    """Run `flow(**params)` on a Dask task runner with an API its workers reach; its final state.

    A server this call starts is stopped at the end, unless `keep_server` (then it stays up for the UI
    and the next run); a reused one keeps running."""
    server = api_server(keep=keep_server)
    if on_server is not None:
        on_server(server)
    try:
        with prefect_api(server):
            return flow.with_options(task_runner=dask_runner(workers, address))(**params, return_state=True)
    finally:
        server.stop()
