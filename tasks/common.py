"""What every stage task shares: the cache key from content digests, the retry rule, result persistence."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from prefect.tasks import Task

from scenemotion.digest import sha256_json
from scenemotion.errors import ScenemotionError


def digest_key(kind: str, *parts: Any) -> str:
    """A Prefect cache key from JSON-able content digests (never from arrays)."""
    return f"scenemotion-{kind}-{sha256_json([str(p) if isinstance(p, Path) else p for p in parts])[:24]}"


def fresh(task: Task, *files: Path) -> Task:
    """`task`, with its cache entry refreshed when a file its cached result names is gone."""
    return task.with_options(refresh_cache=True) if not all(f.exists() for f in files) else task


def stage_cache_key(stage: str) -> Callable[[Any, dict[str, Any]], str]:
    """Cache key of `stage`: its content key (`scenemotion.pipeline.jobs.stage_keys`) and the stores it
    writes to — never a hash of arrays or of the task's inputs, which Prefect would compute per run."""

    def key(_context: Any, parameters: dict[str, Any]) -> str:
        job = parameters["job"]
        stores = sha256_json([job.store, job.cache])[:8]
        return f"scenemotion-{stage}-{parameters['keys'][stage]}-{stores}"

    return key


def transient_only(_task: Task, _task_run: Any, state: Any) -> bool:
    """Retry only what a retry can fix: I/O and worker trouble, not bad input (a ScenemotionError)."""
    try:
        exc = state.result(raise_on_failure=False)
    except Exception:  # the result itself could not be read: retrying is worth it
        return True
    return not isinstance(exc, ScenemotionError)


def stage_options(stage: str, retries: int = 1) -> dict[str, Any]:
    """Keyword arguments of `@task` for a stage task."""
    return dict(name=stage, cache_key_fn=stage_cache_key(stage), persist_result=True, retries=retries,
                retry_delay_seconds=2, retry_condition_fn=transient_only)


def stage_task(stage: str, fn: Callable[..., Any], retries: int = 1) -> Task:
    """`fn(job, keys, scene_sha256)` of `scenemotion.pipeline.sequence` as a cached, retried Prefect task."""
    return Task(fn, **stage_options(stage, retries))
