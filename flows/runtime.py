"""Where flows run: the Prefect API (an existing one, or a local `prefect server` started on demand) and
the Dask task runner (a LocalCluster, or an existing scheduler).

Dask worker processes cannot use Prefect's ephemeral in-process API — each would try to start its own
and time out — so a run on Dask needs a real server. `api_server()` reuses `$PREFECT_API_URL` when set,
else a server an earlier run kept running (`--keep-server`, recorded in the state folder) when it still
answers, else starts one on 127.0.0.1 (SQLite under the state folder) for the length of the run.

A server it starts for one run is tethered to this process (`flows.child`): it stops when this process
ends, however it ends (SIGKILL included). `run_stoppable` runs a flow so that SIGTERM / SIGINT stop the
run within seconds, with one line on stderr. A server started on a host beyond loopback needs Prefect's
basic auth (`PREFECT_SERVER_API_AUTH_STRING`); an existing scheduler (`--dask-address`) is checked with a
short timeout before anything starts, and a `tls://` one gets Dask's TLS `Security`.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

from scenemotion.errors import ScenemotionError
from tasks import state_dir

#: environment of every Dask worker process: one BLAS/OpenMP thread each (the cores are the workers')
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
#: hosts a server may listen on without a login: only this machine reaches them
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
#: seconds a scheduler given by address has to accept a connection before the run gives up
SCHEDULER_TIMEOUT_S = 5.0
T = TypeVar("T")


class OrchestrationError(ScenemotionError):
    """The Prefect server or the Dask cluster could not be reached or started."""


@dataclass
class ApiServer:
    """A Prefect API the flow and every worker talk to; `started` when this process started it."""

    url: str
    started: bool = False
    pid: int | None = None
    auth: str | None = None  # the basic-auth "user:password" of a server this process started with one

    @property
    def ui(self) -> str:
        return self.url.removesuffix("/api")

    def stop(self) -> None:
        """Stop the server if this process started it (a reused or external one keeps running)."""
        if self.started and self.pid:
            drain_prefect_queues()
            _terminate_tree(self.pid)
            self.started = False
            with contextlib.suppress(ValueError):
                _STARTED.remove(self)


#: servers this process started for its runs (not kept): what a SIGTERM / SIGINT stops before exiting
_STARTED: list[ApiServer] = []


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


def drain_prefect_queues() -> None:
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


def _auth_header(auth: str | None) -> dict[str, str]:
    return {"Authorization": "Basic " + base64.b64encode(auth.encode()).decode()} if auth else {}


def _login_refused(url: str, auth: str | None, timeout: float = 10.0) -> bool:
    """Whether the API at `url` answers 401 to a request with `auth` (None: no login sent)."""
    request = urllib.request.Request(f"{url}/admin/version", headers=_auth_header(auth))
    try:
        with urllib.request.urlopen(request, timeout=timeout):
            return False
    except urllib.error.HTTPError as exc:
        return exc.code == 401
    except OSError:
        return False


def _check_login(url: str, what: str) -> None:
    """Raise when the API at `url` wants a login that `$PREFECT_API_AUTH_STRING` does not give."""
    auth = os.environ.get("PREFECT_API_AUTH_STRING") or None
    if _login_refused(url, auth):
        fix = "it is not the one the server was started with" if auth else "it is not set"
        raise OrchestrationError(f"{what} {url} refuses the login (HTTP 401): set PREFECT_API_AUTH_STRING="
                                 f"user:password to the server's PREFECT_SERVER_API_AUTH_STRING ({fix})")


def server_auth(host: str) -> str | None:
    """The basic-auth string a server started on `host` uses (`$PREFECT_SERVER_API_AUTH_STRING`); beyond
    loopback one is required, since anyone who reaches the port could otherwise read and run every flow."""
    auth = os.environ.get("PREFECT_SERVER_API_AUTH_STRING") or None
    if auth is not None and ":" not in auth:
        raise OrchestrationError("PREFECT_SERVER_API_AUTH_STRING must be user:password (basic auth); set it so")
    if auth is None and host not in LOOPBACK_HOSTS:
        raise OrchestrationError(f"--server-host {host}: a Prefect server reachable beyond this machine needs a "
                                 "login; set PREFECT_SERVER_API_AUTH_STRING=user:password (workers then set "
                                 "PREFECT_API_AUTH_STRING to the same), or use --server-host 127.0.0.1")
    return auth


def _client_host(host: str) -> str:
    """The address this machine's clients use for a server listening on `host`."""
    if host in ("0.0.0.0", "", "::"):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def ui_settings_env(host: str, port: int) -> dict[str, str]:
    """What a server started on `host:port` needs for its UI to call its own API (Prefect's UI asks
    `/ui-settings`, which defaults to port 4200, not the `--port` of `prefect server start`). On loopback
    the URL is this machine's; beyond it `$PREFECT_UI_API_URL` wins (the address browsers reach), else
    this machine's host name."""
    env = {"PREFECT_SERVER_API_HOST": host, "PREFECT_SERVER_API_PORT": str(port)}
    if host in LOOPBACK_HOSTS or not os.environ.get("PREFECT_UI_API_URL"):
        where = _client_host(host) if host in LOOPBACK_HOSTS else (
            socket.gethostname() if host in ("0.0.0.0", "", "::") else _client_host(host))
        env["PREFECT_UI_API_URL"] = f"http://{where}:{port}/api"
    else:
        env["PREFECT_UI_API_URL"] = os.environ["PREFECT_UI_API_URL"]
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def api_server(keep: bool = False, timeout_s: float = 120.0, host: str = "127.0.0.1") -> ApiServer:
    """A Prefect API URL every worker can reach: `$PREFECT_API_URL`, a server kept running by an earlier
    run (`keep`), or a new one listening on `host` (127.0.0.1 by default; any other host needs
    `$PREFECT_SERVER_API_AUTH_STRING`, and the server then refuses requests without that login).

    A new server without `keep` is tethered to this process (`flows.child`): it stops when this process
    ends, even by SIGKILL; with `keep` it gets a session of its own, outlives the run and is recorded for
    the next run to reuse."""
    if os.environ.get("PREFECT_API_URL"):
        url = os.environ["PREFECT_API_URL"].rstrip("/")
        if not _healthy(url, timeout=10.0):
            raise OrchestrationError(f"PREFECT_API_URL={url} does not answer; start that server, or unset "
                                     "PREFECT_API_URL to let scenemotion start a local one")
        _check_login(url, "PREFECT_API_URL")
        return ApiServer(url)
    auth = server_auth(host)
    record = _record_file()
    record.parent.mkdir(parents=True, exist_ok=True)
    with open(record.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two runs starting at once: the second finds the first's server
        if record.exists():
            known = json.loads(record.read_text())
            if _healthy(known["url"]):
                return ApiServer(known["url"], started=False, pid=known.get("pid"))
            record.unlink()
        proc, url = _start_server(host, keep)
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
            return ApiServer(url, started=False, pid=proc.pid, auth=auth)
        server = ApiServer(url, started=True, pid=proc.pid, auth=auth)
        _STARTED.append(server)
        return server


def _start_server(host: str, keep: bool) -> tuple[subprocess.Popen, str]:
    """Start `prefect server start` on `host` and a free port; (process, API URL for this machine).

    Without `keep` it runs under `flows.child`, tethered to this process; with `keep`, in its own session."""
    port = _free_port()
    url = f"http://{_client_host(host)}:{port}/api"
    command = ["-m", "prefect", "server", "start", "--host", host, "--port", str(port)]
    if not keep:
        command = ["-m", "flows.child", str(os.getpid()), *command]
    with open(state_dir() / "prefect-server.log", "ab") as log:
        env = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", **ui_settings_env(host, port)}
        env.pop("PREFECT_API_URL", None)
        proc = subprocess.Popen([sys.executable, *command], stdout=log, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL, start_new_session=keep)
    return proc, url


@contextlib.contextmanager
def prefect_api(server: ApiServer) -> Iterator[ApiServer]:
    """Point this process (Prefect settings) and the processes it starts (environment) at `server`, with a
    login: `$PREFECT_API_AUTH_STRING`, else the one this process started the server with."""
    from prefect.settings import PREFECT_API_AUTH_STRING, PREFECT_API_URL, temporary_settings

    env: dict[str, str] = {"PREFECT_API_URL": server.url}
    updates: dict[Any, Any] = {PREFECT_API_URL: server.url}
    auth = os.environ.get("PREFECT_API_AUTH_STRING") or server.auth
    if auth:  # the environment's login wins; settings read at import may predate it
        env["PREFECT_API_AUTH_STRING"] = auth
        updates[PREFECT_API_AUTH_STRING] = auth
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        with temporary_settings(updates=updates):
            yield server
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def local_workers(workers: int | None) -> int:
    """The LocalCluster's worker count: `workers`, else `$SCENEMOTION_DASK_WORKERS`, else 2; at least 1."""
    raw = workers if workers is not None else os.environ.get("SCENEMOTION_DASK_WORKERS", "2")
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise OrchestrationError(f"--workers {raw}: give at least 1 Dask worker (or --dask-address for a cluster)")
    return n


def dask_security(ca: str | None = None, cert: str | None = None, key: str | None = None) -> Any:
    """Dask's TLS `Security` from a CA file and this client's certificate and key (all three, or none: then
    Dask's own config applies, e.g. `$DASK_DISTRIBUTED__COMM__TLS__CA_FILE`); None without any."""
    given = {"--dask-tls-ca": ca, "--dask-tls-cert": cert, "--dask-tls-key": key}
    if not any(given.values()):
        return None
    missing = [flag for flag, v in given.items() if not v]
    if missing:
        raise OrchestrationError(f"{', '.join(missing)} missing: Dask TLS needs the CA file, this client's "
                                 "certificate and its key (--dask-tls-ca, --dask-tls-cert, --dask-tls-key)")
    for flag, path in given.items():
        if not Path(str(path)).is_file():
            raise OrchestrationError(f"{flag} {path}: no such file; give the PEM file the scheduler's TLS uses")
    from distributed.security import Security

    return Security(tls_ca_file=ca, tls_client_cert=cert, tls_client_key=key, require_encryption=True)


def _tls_configured() -> bool:
    import dask.config

    return bool(dask.config.get("distributed.comm.tls.ca-file", None))


def scheduler_host_port(address: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a scheduler address (tcp://host:8786, tls://host:8786, host:8786)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    fix = "give the scheduler's address, e.g. tcp://scheduler:8786 (see deploy/dask/)"
    try:
        scheme, loc = parse_address(address)
        if scheme not in ("tcp", "tls", "ws", "wss"):
            raise ValueError(f"scheme {scheme}")
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise OrchestrationError(f"--dask-address {address!r}: not a scheduler address ({exc}); {fix}") from None
    return scheme, str(host), int(port)


def check_scheduler(address: str, security: Any = None, timeout_s: float = SCHEDULER_TIMEOUT_S) -> None:
    """Raise, within about `timeout_s`, when no Dask scheduler accepts connections at `address`."""
    scheme, host, port = scheduler_host_port(address)
    if scheme in ("tls", "wss") and security is None and not _tls_configured():
        raise OrchestrationError(f"--dask-address {address}: a TLS scheduler needs --dask-tls-ca, --dask-tls-cert "
                                 "and --dask-tls-key (or DASK_DISTRIBUTED__COMM__TLS__CA_FILE and "
                                 "__CLIENT__CERT / __CLIENT__KEY)")
    if security is not None and scheme not in ("tls", "wss"):
        raise OrchestrationError(f"--dask-address {address}: the --dask-tls-* files need a TLS scheduler; "
                                 f"use tls://{host}:{port}")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OrchestrationError(f"--dask-address {address}: no Dask scheduler answers there ({reason}); start "
                                 "one (deploy/dask/), fix the address, or leave --dask-address out for a local "
                                 "cluster") from None
    if security is not None:
        _check_tls_handshake(address, security, timeout_s)


def _check_tls_handshake(address: str, security: Any, timeout_s: float) -> None:
    """Raise when the scheduler at `address` does not complete a TLS handshake with `security`."""
    import asyncio

    from distributed.comm import connect

    async def hello() -> None:
        comm = await connect(address, timeout=timeout_s, **security.get_connection_args("client"))
        await comm.close()

    try:
        asyncio.run(hello())
    except Exception as exc:  # noqa: BLE001 — any failure here means the files do not fit this scheduler
        raise OrchestrationError(f"--dask-address {address}: the TLS handshake failed ({type(exc).__name__}); "
                                 "check that --dask-tls-ca signed the scheduler's certificate and that "
                                 "--dask-tls-cert/--dask-tls-key are a pair it accepts") from None


def dask_runner(workers: int | None = None, address: str | None = None,
                memory_limit: str = "4GiB", security: Any = None) -> Any:
    """A DaskTaskRunner: on the scheduler at `address` (with TLS `security`, else Dask's config), else a
    LocalCluster of `workers` processes, one
    thread each (one room at a time per worker). `$SCENEMOTION_DASK_ADDRESS` / `$SCENEMOTION_DASK_WORKERS`
    are the defaults, so a deployment picks its cluster through its environment; `$SCENEMOTION_PIN_WORKERS=1`
    pins each local worker to one core (`flows.worker`)."""
    from prefect_dask import DaskTaskRunner

    address = address or os.environ.get("SCENEMOTION_DASK_ADDRESS") or None
    if address:
        return DaskTaskRunner(address=address, client_kwargs={"security": security} if security else None)
    n = local_workers(workers)
    env = {**WORKER_ENV, **{k: v for k, v in os.environ.items() if k.startswith(("PREFECT_", "SCENEMOTION_"))}}
    return DaskTaskRunner(cluster_class="distributed.LocalCluster",
                          cluster_kwargs={"n_workers": n, "threads_per_worker": 1, "processes": True,
                                          "memory_limit": memory_limit, "env": env,
                                          # import the library while the cluster starts, not in the first
                                          # room of every worker; optionally one core per worker
                                          "preload": ["flows.worker"],
                                          "dashboard_address": None})


def run_on_dask(flow: Any, params: dict[str, Any], workers: int | None = None, address: str | None = None,
                keep_server: bool = False, on_server: Callable[[ApiServer], None] | None = None,
                security: Any = None, server_host: str = "127.0.0.1") -> Any:
    """Run `flow(**params)` on a Dask task runner with an API its workers reach; its final state.

    The worker count, or the scheduler at `address` (a short connection check), and the server's login
    are checked before any server starts. A server this call starts is stopped at the end, unless
    `keep_server` (then it stays up for the UI and the next run); a reused one keeps running."""
    address = address or os.environ.get("SCENEMOTION_DASK_ADDRESS") or None
    if address:
        check_scheduler(address, security)
    else:
        local_workers(workers)
    server = api_server(keep=keep_server, host=server_host)
    if on_server is not None:
        on_server(server)
    try:
        with prefect_api(server):
            runner = dask_runner(workers, address, security=security)
            return flow.with_options(task_runner=runner)(**params, return_state=True)
    finally:
        server.stop()


def run_stoppable(fn: Callable[[], T]) -> T:
    """`fn()` in a thread while this (main) thread owns SIGTERM and SIGINT: either signal stops the run
    within seconds — one line on stderr, the servers and Dask workers this process started stopped —
    and exits with 128 + the signal's number. (Prefect cannot take SIGTERM over outside the main thread,
    so its crash handling, which would retry the stopped API for minutes, never starts.)"""
    if threading.current_thread() is not threading.main_thread():  # signals belong to the main thread
        return fn()
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 — handed to the main thread as it is
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="scenemotion-run", daemon=True)
    previous = {s: signal.signal(s, _stop_now) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        thread.start()
        while thread.is_alive():
            thread.join(0.5)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def _stop_now(signum: int, frame: Any) -> None:
    """The SIGTERM / SIGINT handler of `run_stoppable`: say so in one line, stop the children, exit."""
    name = signal.Signals(signum).name
    sys.stderr.write(f"stopped by {name}: the Prefect server and Dask workers this run started are stopped; "
                     "run the same command again to resume (finished rooms are cached)\n")
    sys.stderr.flush()
    with open(os.devnull, "wb") as devnull:  # nothing the dying threads write may follow that line
        os.dup2(devnull.fileno(), 2)
    stop_children()
    os._exit(128 + signum)


def stop_children(timeout_s: float = 5.0) -> None:
    """End what this process started for its runs: its servers (SIGTERM, SIGKILL after `timeout_s`) and every
    other child process of its session (Dask workers: SIGKILL). A kept server has a session of its own."""
    import psutil

    servers = {s.pid for s in _STARTED if s.pid}
    session = os.getsid(0)
    procs = []
    for p in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess, ProcessLookupError):
            if os.getsid(p.pid) == session:
                (p.terminate if p.pid in servers else p.kill)()
                procs.append(p)
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
