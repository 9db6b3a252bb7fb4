"""Atomic file writes: write to a temporary name beside the target, then rename over it.

A reader never sees a half-written file, and a crash leaves at most a stray `.tmp-*` file that the
next write of the same target ignores.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


def temp_name(target: str | Path) -> Path:
    """A unique temporary sibling of `target` (same folder, so the rename stays on one filesystem)."""
    target = Path(target)
    return target.with_name(f".{target.name}.tmp-{uuid.uuid4().hex[:12]}")


@contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces `target`, on error it is removed."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(target)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_folder(folder: str | Path) -> Iterator[Path]:
    """Yield a staging folder beside `folder` to fill; on success it becomes `folder` in one rename (when
    another process published the same folder first, its copy stays), and the staging folder never remains."""
    folder = Path(folder)
    staging = temp_name(folder)
    staging.mkdir(parents=True)
    try:
        yield staging
        try:
            staging.rename(folder)
        except OSError:  # another process published the same folder first
            pass
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def remove_stale_temps(folder: str | Path, before: float) -> list[Path]:
    """Remove the staging entries (`.<name>.tmp-*`, `.<name>.old-*`) in `folder` last changed before `before`
    (a time.time()): what a killed writer left behind. Returns what was removed.

    Call it only where this process is the one writer (one writer per sequence folder): a concurrent writer's
    staging that is older than `before` would be removed under it."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        if not entry.name.startswith(".") or not (".tmp-" in entry.name or ".old-" in entry.name):
            continue
        try:
            if entry.lstat().st_mtime >= before:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
        except FileNotFoundError:  # its writer finished (renamed it) meanwhile
            continue
    return removed


def write_bytes_atomic(target: str | Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_json_atomic(target: str | Path, obj: Any) -> None:
    write_bytes_atomic(target, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())
