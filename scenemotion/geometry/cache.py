"""The content-addressed scene cache: `<root>/scenes/<scene sha256>/<config digest>/`.

An entry holds `sdf.parquet`, `maps.parquet`, `bps.parquet` and, written last, `manifest.json`
with the sha256 of each file. An entry counts only when its manifest exists and every file matches
its digest, so a truncated or corrupted entry is detected and rebuilt, never returned. Files are
written under a temporary folder and moved into place data first, manifest last, which keeps this
true on object stores (fsspec URIs such as s3://...) where a folder cannot be renamed atomically.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import uuid
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenemotion.config import PreprocessConfig
from scenemotion.errors import CacheCorruptError
from scenemotion.geometry.bps import BPSFeatures
from scenemotion.geometry.floor import FloorMaps
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.sdf import GridSpec, SDFGrid
from scenemotion.io.tensors import json_metadata, tensor_array, tensor_column, write_parquet

FORMAT = "scenemotion.scene-cache/2"  #: 2: the room region grid (free / solid / outside) beside the SDF
MANIFEST = "manifest.json"
_MAP_NAMES = ("ground_z", "surface_z", "clearance")


def default_cache_root() -> str:
    """`$SCENEMOTION_CACHE`, else `~/.cache/scenemotion`: the cache root when none is given."""
    return os.environ.get("SCENEMOTION_CACHE", str(Path.home() / ".cache" / "scenemotion"))


class SceneCache:
    """A scene cache rooted at a local folder or an fsspec URI."""

    def __init__(self, root: str) -> None:
        self.root = str(root)
        self.fs, self.base = fsspec.core.url_to_fs(self.root)

    def entry(self, scene_digest: str, config_digest: str) -> str:
        return f"{self.base.rstrip('/')}/scenes/{scene_digest}/{config_digest}"

    def uri(self, scene_digest: str, config_digest: str) -> str:
        return self.fs.unstrip_protocol(self.entry(scene_digest, config_digest))

    def load(self, scene_digest: str, config: PreprocessConfig) -> PreprocessedScene | None:
        """The cached result, or None when absent. Raises CacheCorruptError for a broken entry."""
        entry = self.entry(scene_digest, config.digest())
        manifest_path = f"{entry}/{MANIFEST}"
        if not self.fs.exists(manifest_path):
            return None
        try:
            manifest = json.loads(self.fs.cat_file(manifest_path))
            if manifest.get("format") != FORMAT:
                raise ValueError(f"format {manifest.get('format')!r}")
            blobs = {name: self._verified(f"{entry}/{name}", meta) for name, meta in manifest["files"].items()}
            return _decode(scene_digest, config, blobs, manifest, self.uri(scene_digest, config.digest()))
        except CacheCorruptError:
            raise
        except Exception as exc:  # unreadable JSON/parquet, missing key, wrong shape: all mean corrupt
            raise CacheCorruptError(f"scene cache entry {entry} is unreadable ({type(exc).__name__}: {exc})") from exc

    def store(self, pre: PreprocessedScene) -> str:
        """Write an entry (replacing any broken one); returns its URI. A valid entry already there (another
        worker preprocessed the same content meanwhile) is kept as is: readers may be using it."""
        entry = self.entry(pre.scene_digest, pre.config.digest())
        try:
            if self.load(pre.scene_digest, pre.config) is not None:
                return self.uri(pre.scene_digest, pre.config.digest())
        except CacheCorruptError:
            pass  # broken: replaced below
        blobs = _encode(pre)
        manifest = {
            "format": FORMAT,
            "scene_digest": pre.scene_digest,
            "config_digest": pre.config.digest(),
            "config": pre.config.to_dict(),
            "files": {name: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)} for name, b in blobs.items()},
            "timings_s": pre.timings_s,
            "summary": {"grid_shape": list(pre.grid_shape), "walkable_area_m2": pre.floor.walkable_area_m2,
                        "floor_z": pre.floor.floor_z, "bps_cells": int(len(pre.bps.cells))},
        }
        staging = f"{entry}.tmp-{uuid.uuid4().hex[:12]}"
        self.fs.makedirs(staging, exist_ok=True)
        try:
            for name, data in blobs.items():
                self.fs.pipe_file(f"{staging}/{name}", data)
            self.fs.pipe_file(f"{staging}/{MANIFEST}", json.dumps(manifest, indent=2, sort_keys=True).encode())
            self.remove(pre.scene_digest, pre.config.digest())
            self.fs.makedirs(entry, exist_ok=True)
            for name in [*blobs, MANIFEST]:  # the manifest last: it is what makes the entry valid
                self.fs.mv(f"{staging}/{name}", f"{entry}/{name}")
        finally:
            if self.fs.exists(staging):
                self.fs.rm(staging, recursive=True)
        return self.uri(pre.scene_digest, pre.config.digest())

    def remove(self, scene_digest: str, config_digest: str) -> None:
        entry = self.entry(scene_digest, config_digest)
        if self.fs.exists(entry):
            self.fs.rm(entry, recursive=True)

    def _verified(self, path: str, meta: dict[str, Any]) -> bytes:
        data = self.fs.cat_file(path)
        if len(data) != meta["bytes"] or hashlib.sha256(data).hexdigest() != meta["sha256"]:
            raise CacheCorruptError(f"scene cache file {path} does not match its manifest digest")
        return data


def _meta(**values: Any) -> dict[bytes, bytes]:
    return json_metadata(values)


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    write_parquet(table, sink)
    return sink.getvalue()


def _encode(pre: PreprocessedScene) -> dict[str, bytes]:
    spec = pre.sdf.spec
    grid_meta = _meta(origin=spec.origin.tolist(), voxel_m=spec.voxel_m, shape=list(spec.shape),
                      scene_digest=pre.scene_digest, config_digest=pre.config.digest(), format=FORMAT)
    sdf_columns = {"sdf": tensor_array(pre.sdf.values[None])}
    if pre.sdf.region is not None:
        sdf_columns["region"] = tensor_array(pre.sdf.region.astype(np.uint8)[None])
    if pre.labels is not None:
        sdf_columns["label"] = tensor_array(pre.labels.astype(np.int16)[None])
    sdf_table = pa.table(sdf_columns).replace_schema_metadata(
        {**grid_meta, **_meta(label_names={str(k): v for k, v in pre.label_names.items()})})

    floor = pre.floor
    maps = {name: tensor_array(getattr(floor, name)[None]) for name in _MAP_NAMES}
    maps["walkable"] = tensor_array(floor.walkable.astype(np.uint8)[None])
    maps_table = pa.table(maps).replace_schema_metadata(
        {**grid_meta, **_meta(origin_xy=floor.origin_xy.tolist(), cell_m=floor.cell_m, floor_z=floor.floor_z)})

    bps = pre.bps
    bps_table = pa.table({
        "i": pa.array(bps.cells[:, 0].astype(np.int32)),
        "j": pa.array(bps.cells[:, 1].astype(np.int32)),
        "x": pa.array(bps.centers[:, 0].astype(np.float32)),
        "y": pa.array(bps.centers[:, 1].astype(np.float32)),
        "z": pa.array(bps.centers[:, 2].astype(np.float32)),
        "features": tensor_array(bps.features.astype(np.float32)),
    }).replace_schema_metadata({**grid_meta, **_meta(radius_m=bps.radius_m, n_basis=int(len(bps.basis))),
                                b"basis_f32": bps.basis.astype("<f4").tobytes()})
    return {"sdf.parquet": _parquet_bytes(sdf_table), "maps.parquet": _parquet_bytes(maps_table),
            "bps.parquet": _parquet_bytes(bps_table)}


def _read(blob: bytes) -> tuple[pa.Table, dict[str, Any]]:
    table = pq.read_table(io.BytesIO(blob))
    meta = {k.decode(): (v if k == b"basis_f32" else json.loads(v)) for k, v in (table.schema.metadata or {}).items()}
    return table, meta


def _decode(scene_digest: str, config: PreprocessConfig, blobs: dict[str, bytes], manifest: dict[str, Any],
            uri: str) -> PreprocessedScene:
    sdf_table, meta = _read(blobs["sdf.parquet"])
    spec = GridSpec(origin=np.asarray(meta["origin"], dtype=np.float64), voxel_m=float(meta["voxel_m"]),
                    shape=tuple(meta["shape"]))  # type: ignore[arg-type]
    values = tensor_column(sdf_table, "sdf")[0]
    if values.shape != spec.shape:
        raise CacheCorruptError(f"sdf grid shape {values.shape} differs from its metadata {spec.shape}")
    labels = tensor_column(sdf_table, "label")[0] if "label" in sdf_table.column_names else None
    region = tensor_column(sdf_table, "region")[0] if "region" in sdf_table.column_names else None
    names = {int(k): v for k, v in meta.get("label_names", {}).items()}

    maps_table, mmeta = _read(blobs["maps.parquet"])
    maps = {name: tensor_column(maps_table, name)[0] for name in _MAP_NAMES}
    floor = FloorMaps(origin_xy=np.asarray(mmeta["origin_xy"]), cell_m=float(mmeta["cell_m"]),
                      floor_z=float(mmeta["floor_z"]), walkable=tensor_column(maps_table, "walkable")[0].astype(bool),
                      **maps)

    bps_table, bmeta = _read(blobs["bps.parquet"])
    basis = np.frombuffer(bmeta["basis_f32"], dtype="<f4").reshape(-1, 3).copy()
    bps = BPSFeatures(
        basis=basis, radius_m=float(bmeta["radius_m"]),
        cells=np.stack([bps_table.column("i").to_numpy(), bps_table.column("j").to_numpy()], axis=1),
        centers=np.stack([bps_table.column(c).to_numpy() for c in "xyz"], axis=1),
        features=tensor_column(bps_table, "features").reshape(len(bps_table), len(basis)),
    )
    return PreprocessedScene(scene_digest=scene_digest, config=config,
                             sdf=SDFGrid(spec=spec, values=values, region=region),
                             floor=floor, bps=bps, labels=labels, label_names=names,
                             timings_s=dict(manifest.get("timings_s", {})), cache_hit=True, cache_uri=uri)
