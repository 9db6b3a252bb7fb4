"""`scenemotion collection` owns its children and fails cleanly (issue 16, items 5-8), with real processes:

- SIGKILL of the CLI's own pid takes the Prefect server and the Dask workers it started along;
- SIGTERM / SIGINT stop it within 10 s, with one line on stderr and no traceback;
- bad arguments and an unreachable `--dask-address` are one line and exit 2, before any server starts.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from conftest import REPO, SAMPLE_SCENES

pytest.importorskip("flows.runtime")
from typer.testing import CliRunner  # noqa: E402

from scenemotion.cli import app  # noqa: E402
from tasks import state_dir  # noqa: E402

ROOM = SAMPLE_SCENES / "bedroom_0.ply"
FAST = ["--actions", "sit,stand", "--no-optimize", "--no-preview", "--no-glb"]
STOP_LINE = re.compile(r"^stopped by (SIGTERM|SIGINT): .*run the same command again to resume")


class Cli:
    """A `scenemotion collection` subprocess in its own session, its stdout and stderr read as they come."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "scenemotion.cli", "collection", *args], cwd=REPO,
                                     env={**os.environ, **(env or {})}, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(s, lines), daemon=True)
                         for s, lines in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._readers:
            t.start()

    @staticmethod
    def _read(stream, lines: list[str]) -> None:
        for line in stream:
            lines.append(line.rstrip("\n"))

    def ui_port(self, timeout_s: float = 240.0) -> int:
        """The port of the Prefect server it started, once it printed the UI's address."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            for line in self.out:
                if m := re.match(r"Prefect UI http://127\.0\.0\.1:(\d+)", line):
                    return int(m.group(1))
            time.sleep(0.2)
        raise AssertionError(f"no Prefect UI line; stdout {self.out}, stderr tail {self.err[-5:]}")

    def children_with_a_worker(self, timeout_s: float = 240.0) -> list[psutil.Process]:
        """Its descendants once a Dask worker process is among them (the server and the cluster are up)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
            if any("spawn_main" in " ".join(_cmdline(k)) for k in kids):
                return kids
            time.sleep(0.2)
        raise AssertionError(f"no Dask worker started; stderr tail {self.err[-5:]}")

    def finish(self) -> None:
        """Kill whatever is left of its session (a failed test must not leave processes behind)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(30)
        for t in self._readers:
            t.join(10)


def _cmdline(p: psutil.Process) -> list[str]:
    try:
        return p.cmdline()
    except psutil.Error:
        return []


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _args(tmp_path: Path) -> list[str]:
    return [str(ROOM), *FAST, "--workers", "1", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]


def test_sigkill_of_the_cli_takes_its_prefect_server_and_dask_workers_along(tmp_path: Path) -> None:
    cli = Cli(_args(tmp_path))
    try:
        port = cli.ui_port()
        kids = cli.children_with_a_worker()
        assert _port_open(port)
        os.kill(cli.proc.pid, signal.SIGKILL)  # the CLI's pid alone, as the OOM killer does: not its group
        cli.proc.wait(10)
        _, alive = psutil.wait_procs(kids, timeout=10)
        assert not alive, [(_cmdline(p)[:6], p.pid) for p in alive]
        assert not _port_open(port)
    finally:
        cli.finish()


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)],
                         ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_cli_within_10_s_with_one_line_and_no_traceback(tmp_path: Path, sig: int) -> None:
    cli = Cli(_args(tmp_path))
    try:
        port = cli.ui_port()
        kids = cli.children_with_a_worker()
        t0 = time.monotonic()
        os.kill(cli.proc.pid, sig)
        rc = cli.proc.wait(30)
        took = time.monotonic() - t0
        cli.finish()
        assert rc == 128 + sig
        assert took < 10.0, f"stopping took {took:.1f} s"
        text = "\n".join(cli.err)
        assert "Traceback" not in text and "Crash detected" not in text
        stops = [line for line in cli.err if STOP_LINE.match(line)]
        assert len(stops) == 1 and stops[0].startswith(f"stopped by {signal.Signals(sig).name}")
        assert [line for line in cli.err if line.strip()][-1] == stops[0]  # nothing follows the one line
        _, alive = psutil.wait_procs(kids, timeout=5)
        assert not alive and not _port_open(port)
        assert not any("report " in line for line in cli.out)  # no file the stopped run never wrote is listed
    finally:
        cli.finish()


def _server_log_size() -> int:
    log = state_dir() / "prefect-server.log"
    return log.stat().st_size if log.exists() else 0


def _server_processes() -> set[int]:
    return {p.pid for p in psutil.Process().children(recursive=True) if "server" in _cmdline(p)}


@pytest.mark.parametrize("args, names", [
    (["--actions", "sit,fly"], "fly"),
    (["--samples", "0"], "samples=0"),
    (["--workers", "0"], "--workers 0"),
    (["--up", "x"], "--up 'x'"),
    (["--dask-address", "notaurl"], "notaurl"),
    (["--dask-address", "tcp://127.0.0.1:1"], "tcp://127.0.0.1:1"),
    (["--dask-address", "tls://127.0.0.1:1"], "--dask-tls-ca"),
    (["--dask-tls-ca", "ca.pem"], "--dask-tls-cert"),
    (["--server-host", "0.0.0.0"], "PREFECT_SERVER_API_AUTH_STRING"),
], ids=["unknown-action", "no-samples", "no-workers", "bad-up", "notaurl", "refused", "tls-without-files",
        "half-tls", "open-server-without-login"])
def test_bad_arguments_are_one_line_and_exit_2_before_any_server_starts(tmp_path: Path, monkeypatch,
                                                                        args: list[str], names: str) -> None:
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    monkeypatch.delenv("PREFECT_SERVER_API_AUTH_STRING", raising=False)
    out = tmp_path / "out"
    servers, log_size = _server_processes(), _server_log_size()
    t0 = time.monotonic()
    result = CliRunner().invoke(app, ["collection", str(ROOM), "--out", str(out), *args])
    took = time.monotonic() - t0
    assert result.exit_code == 2, (result.stdout, result.stderr, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and names in lines[0], result.stderr
    assert result.stdout == ""  # no UI address, no report.json / collection.json that were never written
    assert took < 10.0, f"{took:.1f} s before saying no"
    assert _no_server_started(servers, log_size) and not out.exists()


def _no_server_started(servers: set[int], log_size: int) -> bool:
    """No Prefect server was started meanwhile: none among the children, nothing appended to its log."""
    return _server_processes() <= servers and _server_log_size() == log_size


def test_an_unreachable_dask_address_exits_2_with_one_line_from_a_real_process(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    proc = subprocess.run([sys.executable, "-m", "scenemotion.cli", "collection", str(ROOM), "--dask-address",
                           "tcp://127.0.0.1:1", "--out", str(tmp_path / "out")], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "error: --dask-address tcp://127.0.0.1:1: no Dask scheduler answers there (Connection refused); start one "
        "(deploy/dask/), fix the address, or leave --dask-address out for a local cluster"]
    assert proc.stdout == "" and not (tmp_path / "out").exists()
