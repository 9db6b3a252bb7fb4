"""What every task shares: cache keys from content digests, the stale-file refresh, the retry rule."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect.tasks import Task

from scenemotion.digest import sha256_json
from scenemotion.errors import ScenemotionError


def digest_key(kind: str, *parts: Any) -> str:
    """A Prefect cache key from JSON-able content digests (never from arrays)."""
    return f"scenemotion-{kind}-{sha256_json([str(p) if isinstance(p, Path) else p for p in parts])[:24]}"


def fresh(task: Task, *files: Path) -> Task:
    """`task`, with its cache entry refreshed when a file its cached result names is gone."""
    return task.with_options(refresh_cache=True) if not all(f.exists() for f in files) else task


def transient_only(_task: Task, _task_run: Any, state: Any) -> bool:
    """Retry only what a retry can fix: I/O and worker trouble, not bad input (a ScenemotionError)."""
    try:
        exc = state.result(raise_on_failure=False)
    except Exception:  # the result itself could not be read: retrying is worth it
        return True
    return not isinstance(exc, ScenemotionError)
