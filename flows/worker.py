"""Dask worker preload (`--preload flows.worker`): import the library and tasks while the worker starts,
and, with `SCENEMOTION_PIN_WORKERS=1`, pin each worker process to its own core.

Pinning matters when workers ≈ cores: the native libraries of preprocessing (open3d's TBB, libigl)
start a thread per core in every worker, so N unpinned workers on N cores oversubscribe them. A worker
named k gets core k mod (cores this process may use).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any


def pin_process(core: int) -> None:
    """Restrict every thread of this process (and those it starts later) to `core`."""
    for tid in os.listdir("/proc/self/task") if Path("/proc/self/task").is_dir() else [0]:
        try:
            os.sched_setaffinity(int(tid), {core})
        except OSError:  # a thread that ended meanwhile
            continue


def dask_setup(worker: Any) -> None:
    """Called by Dask in each worker process when it starts."""
    import tasks.room  # noqa: F401  (the library, torch and the stage tasks, imported once per worker)

    if os.environ.get("SCENEMOTION_PIN_WORKERS") == "1" and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        name = str(worker.name)
        index = int(name) if name.isdigit() else sum(map(ord, name))
        pin_process(cores[index % len(cores)])
