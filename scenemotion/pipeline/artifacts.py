"""The stage store: each stage result of a populate sequence as one `.npz` under a folder or fsspec URI.

    <root>/stages/<stage>/<key>.npz

`key` is a content digest of everything the result depends on (`stage_key`), so the file name says
what is inside and any worker that can reach `root` (a shared folder, `s3://bucket/prefix`, …) can
read a result another worker wrote. A result is written under a temporary name and moved into place,
so a reader never sees half a file. Results are dataclasses of numpy arrays and JSON scalars
(`Anchors`, `PlannedPath`, `CompletedMotion`, `FinalMotion`, and lists of them), packed losslessly.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import typing
import uuid
import zipfile
from pathlib import Path
from typing import Any

import fsspec
from fsspec.implementations.local import LocalFileSystem
import numpy as np

from scenemotion.anchors.sample import Anchors
from scenemotion.completion.inference import CompletedMotion
from scenemotion.digest import sha256_json
from scenemotion.errors import CacheCorruptError
from scenemotion.pipeline.stages import FinalMotion
from scenemotion.planning.plan import PlannedPath

FORMAT = "scenemotion.stage-result/1"
_CLASSES: dict[str, type] = {c.__name__: c for c in (Anchors, PlannedPath, CompletedMotion, FinalMotion)}
_EPOCH = (1980, 1, 1, 0, 0, 0)


def stage_key(stage: str, version: int, **inputs: Any) -> str:
    """The 24-hex-digit key of a stage result from JSON-able inputs: upstream keys, config digests, seed,
    checkpoint sha256s. Never arrays: equal inputs give equal keys on every machine."""
    return sha256_json({"stage": stage, "version": version, **inputs})[:24]


def _pack(obj: Any, prefix: str, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, np.ndarray):
        arrays[prefix] = obj
        return {"__array__": prefix}
    if dataclasses.is_dataclass(obj) and type(obj).__name__ in _CLASSES:
        return {"__class__": type(obj).__name__,
                "fields": {f.name: _pack(getattr(obj, f.name), f"{prefix}/{f.name}", arrays)
                           for f in dataclasses.fields(obj)}}
    if isinstance(obj, (list, tuple)):
        return [_pack(v, f"{prefix}/{i}", arrays) for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        return {"__dict__": {k: _pack(v, f"{prefix}/{k}", arrays) for k, v in obj.items()}}
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    raise TypeError(f"stage results hold arrays, dataclasses, lists, dicts and scalars, not {type(obj).__name__}")


def _unpack(node: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(node, list):
        return [_unpack(v, arrays) for v in node]
    if not isinstance(node, dict):
        return node
    if "__array__" in node:
        return arrays[node["__array__"]]
    if "__dict__" in node:
        return {k: _unpack(v, arrays) for k, v in node["__dict__"].items()}
    cls = _CLASSES[node["__class__"]]
    hints = typing.get_type_hints(cls)
    values = {}
    for name, v in node["fields"].items():
        value = _unpack(v, arrays)
        if typing.get_origin(hints.get(name)) is tuple and isinstance(value, list):
            value = tuple(value)
        values[name] = value
    return cls(**values)


def pack_result(value: Any, meta: dict[str, Any]) -> bytes:
    """A stage result and its metadata as the bytes of a deterministic `.npz` (fixed member timestamps)."""
    arrays: dict[str, np.ndarray] = {}
    tree = _pack(value, "v", arrays)
    doc = json.dumps({"format": FORMAT, "meta": meta, "tree": tree}, sort_keys=True).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        members = {"__doc__": np.frombuffer(doc, dtype=np.uint8), **arrays}
        for name in sorted(members):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(members[name]), allow_pickle=False)
    return buf.getvalue()


def unpack_result(data: bytes, where: str) -> tuple[Any, dict[str, Any]]:
    """(value, meta) of `pack_result` bytes; CacheCorruptError naming `where` when they are not one."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        doc = json.loads(arrays.pop("__doc__").tobytes())
        if doc.get("format") != FORMAT:
            raise ValueError(f"format {doc.get('format')!r}")
        return _unpack(doc["tree"], arrays), doc["meta"]
    except Exception as exc:  # zip, npy, JSON or structure errors all mean the file is not a stage result
        raise CacheCorruptError(f"stage result {where} is unreadable ({type(exc).__name__}: {exc}); "
                                "delete it and run again to recompute it") from exc


class StageStore:
    """Stage results under a local folder or an fsspec URI (`s3://…`, `gs://…`, `file://…`)."""

    def __init__(self, root: str | Path) -> None:
        self.root = str(root)
        self.fs, self.base = fsspec.core.url_to_fs(self.root)

    def path(self, stage: str, key: str) -> str:
        return f"{self.base.rstrip('/')}/stages/{stage}/{key}.npz"

    def uri(self, stage: str, key: str) -> str:
        return self.fs.unstrip_protocol(self.path(stage, key))

    def exists(self, stage: str, key: str) -> bool:
        return bool(self.fs.exists(self.path(stage, key)))

    def put(self, stage: str, key: str, value: Any, meta: dict[str, Any] | None = None) -> str:
        """Write a result (replacing any old one whole); returns its URI."""
        data = pack_result(value, {"stage": stage, "key": key, **(meta or {})})
        final = self.path(stage, key)
        self.fs.makedirs(final.rsplit("/", 1)[0], exist_ok=True)
        staging = f"{final}.tmp-{uuid.uuid4().hex[:12]}"
        self.fs.pipe_file(staging, data)
        try:
            self.fs.mv(staging, final)
        finally:
            if self.fs.exists(staging):
                self.fs.rm(staging)
        return self.fs.unstrip_protocol(final)

    def get(self, stage: str, key: str) -> tuple[Any, dict[str, Any]]:
        """(value, meta) of a stored result; CacheCorruptError when it is missing or unreadable."""
        path = self.path(stage, key)
        try:
            data = self.fs.cat_file(path)
        except FileNotFoundError as exc:
            raise CacheCorruptError(f"stage result {self.fs.unstrip_protocol(path)} is missing; run the "
                                    f"flow again (its cache entry is refreshed when the file is gone)") from exc
        return unpack_result(data, self.fs.unstrip_protocol(path))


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
        staging = folder.with_name(f".{folder.name}.tmp-{uuid.uuid4().hex[:8]}")
        staging.mkdir()
        try:
            fs.get_file(path, str(staging / target.name))
            sidecar = path.rsplit(".", 1)[0] + ".labels.json"  # see geometry.scene.labels_path_for
            if fs.exists(sidecar):
                fs.get_file(sidecar, str(staging / (target.stem + ".labels.json")))
            try:
                staging.rename(folder)
            except OSError:  # another process brought the same version first
                pass
        finally:
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)
    return target
