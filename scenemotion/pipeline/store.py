"""The stage store: each stage result of a populate sequence as one `.npz` under a folder or fsspec URI.

    <root>/stages/<stage>/<key>.npz

`key` is a content digest of everything the result depends on (`scenemotion.ids.stage_key`), so the file name says
what is inside and any worker that can reach `root` (a shared folder, `s3://bucket/prefix`, …) can
read a result another worker wrote. A result is written under a temporary name and moved into place,
so a reader never sees half a file. Results are dataclasses of numpy arrays and JSON scalars
(`Anchors`, `PlannedPath`, `CompletedMotion`, `FinalMotion`, and lists of them), packed losslessly.
"""

from __future__ import annotations

import dataclasses
import io
import json
import typing
import uuid
import zipfile
from pathlib import Path
from typing import Any, Protocol

import fsspec
import numpy as np

from scenemotion.anchors.sample import Anchors
from scenemotion.completion.inference import CompletedMotion
from scenemotion.errors import CacheCorruptError
from scenemotion.optimize.motion import FinalMotion
from scenemotion.pipeline.results import SampleFailure
from scenemotion.planning.plan import PlannedPath

FORMAT = "scenemotion.stage-result/1"
_CLASSES: dict[str, type] = {c.__name__: c for c in (Anchors, PlannedPath, CompletedMotion, FinalMotion,
                                                     SampleFailure)}
_EPOCH = (1980, 1, 1, 0, 0, 0)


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


class Store(Protocol):
    """Where a sequence's stage results go: `StageStore` (files, shared by workers) or `MemoryStore`."""

    def uri(self, stage: str, key: str) -> str: ...

    def exists(self, stage: str, key: str) -> bool: ...

    def put(self, stage: str, key: str, value: Any, meta: dict[str, Any] | None = None) -> str: ...

    def get(self, stage: str, key: str) -> tuple[Any, dict[str, Any]]: ...


class MemoryStore:
    """Stage results kept as objects in this process (what `populate` uses: nothing is packed or written)."""

    def __init__(self) -> None:
        self._items: dict[tuple[str, str], tuple[Any, dict[str, Any]]] = {}

    def uri(self, stage: str, key: str) -> str:
        return f"memory-store:{stage}/{key}"

    def exists(self, stage: str, key: str) -> bool:
        return (stage, key) in self._items

    def put(self, stage: str, key: str, value: Any, meta: dict[str, Any] | None = None) -> str:
        self._items[(stage, key)] = (value, {"stage": stage, "key": key, **(meta or {})})
        return self.uri(stage, key)

    def get(self, stage: str, key: str) -> tuple[Any, dict[str, Any]]:
        try:
            return self._items[(stage, key)]
        except KeyError:
            raise CacheCorruptError(f"stage result {self.uri(stage, key)} was never computed in this process") from None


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
