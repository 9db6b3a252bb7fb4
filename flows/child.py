"""Run a Python module as a child that dies with its parent: `python -m flows.child PARENT_PID -m MODULE ARGS…`.

`flows.runtime` starts the Prefect server of a run this way. A watchdog thread polls the parent's pid; when
the parent is gone (exited, or SIGKILLed, e.g. by the OOM killer) this process is sent SIGTERM, its own
clean shutdown, and exits hard after `GRACE_S` if that hangs. So a killed `scenemotion collection` never
leaves a server behind. Polling the parent pid, unlike a parent-death signal, does not depend on which
thread of the parent started this process, and works on every POSIX system.
"""

from __future__ import annotations

import os
import runpy
import signal
import sys
import threading
import time

#: seconds between two looks at the parent, and the most a clean shutdown may take after it is gone
POLL_S = 0.25
GRACE_S = 6.0


def parent_alive(parent: int) -> bool:
    """Whether this process still has `parent` as its parent (an orphan is adopted by another pid)."""
    return os.getppid() == parent


def watch(parent: int) -> None:
    """Stop this process once `parent` is gone: SIGTERM to itself, then a hard exit after GRACE_S."""
    while parent_alive(parent):
        time.sleep(POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(GRACE_S)
    os._exit(1)


def main(argv: list[str]) -> None:
    """`PARENT_PID -m MODULE ARGS…`: watch the parent, then run MODULE as `python -m MODULE ARGS…` would."""
    if len(argv) < 3 or argv[1] != "-m":
        raise SystemExit("usage: python -m flows.child PARENT_PID -m MODULE [ARGS...]")
    parent = int(argv[0])
    if not parent_alive(parent):  # the parent died before this process got here
        raise SystemExit(1)
    threading.Thread(target=watch, args=(parent,), name="parent-watchdog", daemon=True).start()
    sys.argv = [argv[2], *argv[3:]]
    runpy.run_module(argv[2], run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
