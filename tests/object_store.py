"""A real S3-protocol endpoint on this machine for tests and benchmarks: moto's standalone server
(`moto_server`, PyPI `moto[server]`), reached through s3fs with `AWS_ENDPOINT_URL`."""

from __future__ import annotations

import contextlib
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Iterator

#: what s3fs (botocore) needs to reach the local endpoint; the keys are moto's, any value works
S3_ENV = {"AWS_ACCESS_KEY_ID": "scenemotion-test", "AWS_SECRET_ACCESS_KEY": "scenemotion-test",
          "AWS_DEFAULT_REGION": "us-east-1"}


def moto_available() -> str | None:
    """None when a moto server and s3fs can run here, else why not (for pytest.skip)."""
    try:
        import moto  # noqa: F401
        import s3fs  # noqa: F401
    except ImportError as exc:
        return f"{exc.name} is not installed (pip install 'moto[server]' s3fs; make setup installs both)"
    if not _server_command():
        return "moto_server is not on PATH (pip install 'moto[server]')"
    return None


def _server_command() -> list[str] | None:
    exe = Path(sys.executable).with_name("moto_server")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("moto_server")
    return [found] if found else None


@contextlib.contextmanager
def s3_endpoint(log: Path) -> Iterator[str]:
    """Start moto's S3 server on a free port, point this process's environment at it (with
    `pytest.MonkeyPatch`, restored on exit) and yield its URL; the server is stopped on exit."""
    import pytest

    command = _server_command()
    if command is None:
        raise RuntimeError(moto_available() or "moto_server not found")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    with open(log, "ab") as out:
        proc = subprocess.Popen([*command, "-H", "127.0.0.1", "-p", str(port)], stdout=out, stderr=subprocess.STDOUT)
    try:
        _wait_for(url, proc, log)
        with pytest.MonkeyPatch.context() as mp:
            for k, v in {**S3_ENV, "AWS_ENDPOINT_URL": url}.items():
                mp.setenv(k, v)
            yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _wait_for(url: str, proc: subprocess.Popen, log: Path, timeout_s: float = 30.0) -> None:
    """Return once the server at `url` answers HTTP; raise when it exits or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            urllib.request.urlopen(url, timeout=1).close()
            return
        except urllib.error.HTTPError:  # it answers: up
            return
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"moto_server did not start on {url}; see {log}") from None
            time.sleep(0.2)


def make_bucket(name: str) -> None:
    """Create bucket `name` on the endpoint the environment points at."""
    import fsspec

    fs = fsspec.filesystem("s3", skip_instance_cache=True)
    fs.mkdir(name)
