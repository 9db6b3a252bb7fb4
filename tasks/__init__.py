"""Prefect tasks: the six stage tasks (`stages`), the room task (`room`), training, rooms and evaluation tasks,
each a thin wrapper over a library function with its cache key and retries.

Importing this package sets Prefect's defaults for scenemotion before Prefect is imported: its home
inside the project's state folder (`$SCENEMOTION_STATE`, default `./.scenemotion`) and no analytics.
Values already in the environment win.
"""

from __future__ import annotations

import os
from pathlib import Path


def state_dir() -> Path:
    """The project's state folder: Prefect's home, server log, run summaries (`$SCENEMOTION_STATE`)."""
    return Path(os.environ.get("SCENEMOTION_STATE", ".scenemotion")).resolve()


os.environ.setdefault("PREFECT_HOME", str(state_dir() / "prefect"))
Path(os.environ["PREFECT_HOME"]).mkdir(parents=True, exist_ok=True)
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
