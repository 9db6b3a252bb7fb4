"""A real, throw-away PostgreSQL 15 server (Debian's package) for tests and benchmarks of a Prefect server
backed by PostgreSQL instead of SQLite.

    with postgres_server(tmp_path) as url:   # postgresql+asyncpg://postgres@127.0.0.1:PORT/prefect
        os.environ["PREFECT_API_DATABASE_CONNECTION_URL"] = url

The cluster (data and unix socket) lives in a private temporary folder owned by the `postgres` OS user,
since PostgreSQL refuses to run as root and pytest's 0700 temp folders are closed to other users; the
server's log is copied to `<folder>/postgres.log` when it stops. Local trust authentication on
127.0.0.1 only: for tests, never for a deployment.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

#: where Debian's postgresql-15 package puts initdb, pg_ctl, postgres, createdb
PG_BIN = Path("/usr/lib/postgresql/15/bin")
#: the OS user the server runs as when this process is root
PG_USER = "postgres"
#: the database Prefect's server gets
DATABASE = "prefect"
#: seconds the server has to accept connections
START_TIMEOUT_S = 60.0


class PostgresError(RuntimeError):
    """The PostgreSQL server could not be set up, started or stopped (the message has its log's tail)."""


def postgres_available() -> str | None:
    """None when a PostgreSQL 15 server can run here, else why not (for `pytest.skip(reason)`)."""
    missing = [name for name in ("initdb", "pg_ctl", "postgres", "createdb") if not (PG_BIN / name).is_file()]
    if missing:
        return (f"Debian package postgresql 15 is not installed ({', '.join(missing)} missing in {PG_BIN}): "
                "apt-get install postgresql-15")
    if os.geteuid() == 0:
        try:
            pwd.getpwnam(PG_USER)
        except KeyError:
            return f"PostgreSQL refuses to run as root and there is no '{PG_USER}' OS user to run it as"
        if shutil.which("runuser") is None:
            return f"PostgreSQL refuses to run as root and runuser (util-linux) is missing to run it as '{PG_USER}'"
    try:
        import asyncpg  # noqa: F401 — Prefect's server and `query` talk to PostgreSQL through it
    except ImportError:
        return "asyncpg is not installed (Prefect's PostgreSQL driver): pip install asyncpg"
    return None


def _as_server_user(args: list[str]) -> list[str]:
    """`args` run as the postgres OS user when this process is root (PostgreSQL refuses root), else as is."""
    return ["runuser", "-u", PG_USER, "--", *args] if os.geteuid() == 0 else args


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tail(log: Path, lines: int = 30) -> str:
    try:
        return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no server log)"


def _run(args: list[str], cwd: Path, what: str, log: Path | None = None) -> None:
    """Run a PostgreSQL client program; raise PostgresError with its output (and the server log's tail)."""
    done = subprocess.run(_as_server_user(args), cwd=cwd, capture_output=True, text=True, timeout=START_TIMEOUT_S,
                          check=False)
    if done.returncode != 0:
        tail = f"\n--- server log (tail) ---\n{_tail(log)}" if log is not None else ""
        raise PostgresError(f"{what} failed (exit {done.returncode}): {(done.stderr or done.stdout).strip()}{tail}")


def _postmaster_pid(data: Path) -> int | None:
    try:
        return int((data / "postmaster.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _wait_gone(pid: int, timeout_s: float) -> bool:
    """Whether process `pid` ended within `timeout_s` (it is not our child: poll with signal 0)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


@contextlib.contextmanager
def postgres_server(folder: Path, durable: bool = False) -> Iterator[str]:
    """Start a PostgreSQL 15 server on 127.0.0.1 and a free port, wait until it accepts connections (pg_ctl -w),
    create an empty `prefect` database and yield its SQLAlchemy URL (postgresql+asyncpg://...); on exit stop
    it (pg_ctl stop -m fast), leaving no process behind and only its log (`<folder>/postgres.log`).

    `durable=False` turns fsync off (a test's database need not survive a power cut; it is much faster)."""
    reason = postgres_available()
    if reason:
        raise PostgresError(reason)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="scenemotion-pg-"))
    if os.geteuid() == 0:
        user = pwd.getpwnam(PG_USER)
        os.chown(root, user.pw_uid, user.pw_gid)
    data, log, port = root / "data", root / "postgres.log", _free_port()
    options = f"-c listen_addresses=127.0.0.1 -p {port} -k {root}" + ("" if durable else " -c fsync=off")
    pid: int | None = None
    try:
        _run([str(PG_BIN / "initdb"), "-D", str(data), "--auth=trust", "-U", PG_USER, "--encoding=UTF8",
              "--locale=C", "--no-sync"], root, "initdb")
        _run([str(PG_BIN / "pg_ctl"), "start", "-D", str(data), "-l", str(log), "-w", "-t", str(int(START_TIMEOUT_S)),
              "-o", options], root, f"pg_ctl start (port {port})", log)
        pid = _postmaster_pid(data)
        _run([str(PG_BIN / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", PG_USER, DATABASE], root,
             f"createdb {DATABASE}", log)
        yield f"postgresql+asyncpg://{PG_USER}@127.0.0.1:{port}/{DATABASE}"
    finally:
        pid = pid or _postmaster_pid(data)
        if pid is not None:
            subprocess.run(_as_server_user([str(PG_BIN / "pg_ctl"), "stop", "-D", str(data), "-m", "fast", "-w"]),
                           cwd=root, capture_output=True, timeout=START_TIMEOUT_S, check=False)
            if not _wait_gone(pid, 10.0):  # a stop that did not take: end the postmaster (its backends follow)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(OSError):
            shutil.copyfile(log, folder / "postgres.log")
        shutil.rmtree(root, ignore_errors=True)


def query(url: str, sql: str, *args: Any) -> list[tuple[Any, ...]]:
    """The rows of one SQL query on the database at SQLAlchemy `url` (asyncpg, the driver Prefect uses)."""
    import asyncpg

    async def fetch() -> list[tuple[Any, ...]]:
        conn = await asyncpg.connect(url.replace("postgresql+asyncpg://", "postgresql://", 1))
        try:
            return [tuple(r) for r in await conn.fetch(sql, *args)]
        finally:
            await conn.close()

    return asyncio.run(fetch())
