"""Local copies of remote inputs: a scene named by an fsspec URI (`s3://…`) is downloaded once per object
version into a scratch folder, with its `.labels.json` sidecar; local paths are used as they are."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import fsspec
from fsspec.implementations.local import LocalFileSystem

from scenemotion.digest import sha256_json
from scenemotion.io.atomic import atomic_folder


def _version_of(fs: fsspec.AbstractFileSystem, path: str) -> list[Any]:
    """What changes when a remote object changes: size and whichever of ETag / mtime the store reports."""
    info = fs.info(path)
    return [info.get("size"), info.get("ETag") or info.get("etag") or info.get("md5Hash"),
            str(info.get("LastModified") or info.get("mtime") or info.get("updated") or "")]


def local_copy(uri: str | Path, scratch: str | Path) -> Path:
    """A local path for `uri`: the path itself for local files, else a download into `scratch`, named by
    the URI and the object's size / ETag / modification time (a changed object is fetched again), with
    its `.labels.json` sidecar; mesh and sidecar arrive together (staged, then one rename)."""
    fs, path = fsspec.core.url_to_fs(str(uri))
    if isinstance(fs, LocalFileSystem):
        return Path(path)
    if not fs.exists(path):
        raise FileNotFoundError(f"scene {uri} does not exist")
    folder = Path(scratch) / "inputs" / sha256_json([str(uri), _version_of(fs, path)])[:16]
    target = folder / Path(path).name
    if not target.exists():
        folder.parent.mkdir(parents=True, exist_ok=True)
        with atomic_folder(folder) as staging:  # another process may bring the same version first
            fs.get_file(path, str(staging / target.name))
            sidecar = path.rsplit(".", 1)[0] + ".labels.json"  # see geometry.scene.labels_path_for
            if fs.exists(sidecar):
                fs.get_file(sidecar, str(staging / (target.stem + ".labels.json")))
    return target
