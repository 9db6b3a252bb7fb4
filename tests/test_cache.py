"""The scene cache: exact round trip, content-addressed keys, corruption detected and rebuilt."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from scenemotion.config import PreprocessConfig
from scenemotion.errors import CacheCorruptError
from scenemotion.geometry import preprocess_scene
from scenemotion.geometry.cache import SceneCache

from conftest import shell, table, write

# a coarser grid keeps these tests fast; the cache logic does not depend on resolution
FAST = PreprocessConfig(voxel_m=0.1, bps_points=64)


def _entry_files(cache_root):
    return sorted(p for p in cache_root.rglob("*") if p.is_file())


def assert_same(a, b):
    assert a.scene_digest == b.scene_digest and a.config == b.config
    assert np.array_equal(a.sdf.values, b.sdf.values)
    assert np.array_equal(a.sdf.spec.origin, b.sdf.spec.origin) and a.sdf.spec.shape == b.sdf.spec.shape
    for name in ("ground_z", "surface_z", "clearance", "walkable"):
        assert np.array_equal(getattr(a.floor, name), getattr(b.floor, name), equal_nan=name != "walkable")
    assert a.floor.floor_z == b.floor.floor_z
    for name in ("basis", "cells", "centers", "features"):
        assert np.array_equal(getattr(a.bps, name), getattr(b.bps, name))


def test_round_trip_through_the_cache_is_exact(table_room, tmp_path):
    computed = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    loaded = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    assert not computed.cache_hit and loaded.cache_hit
    assert_same(computed, loaded)


def test_round_trip_through_an_fsspec_uri(table_room, tmp_path):
    uri = "memory://scenemotion-test-cache"
    computed = preprocess_scene(table_room, FAST, cache_root=uri)
    loaded = preprocess_scene(table_room, FAST, cache_root=uri)
    assert loaded.cache_hit and loaded.cache_uri.startswith("memory://")
    assert_same(computed, loaded)


def test_semantic_labels_round_trip(tmp_path, sample_room):
    computed = preprocess_scene(sample_room, FAST, cache_root=tmp_path)
    loaded = preprocess_scene(sample_room, FAST, cache_root=tmp_path)
    assert computed.labels is not None and np.array_equal(computed.labels, loaded.labels)
    assert loaded.label_names == computed.label_names and "floor" in loaded.label_names.values()


def test_a_changed_config_or_mesh_gives_a_new_key(table_room, tmp_path):
    a = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    b = preprocess_scene(table_room, FAST.replace(body_radius_m=0.25), cache_root=tmp_path)
    assert not b.cache_hit and a.cache_uri != b.cache_uri
    moved = write(shell(4.0, 3.0) + table((2.2, 1.5)), table_room.with_name("moved.ply"))
    c = preprocess_scene(moved, FAST, cache_root=tmp_path)
    assert not c.cache_hit and c.scene_digest != a.scene_digest
    assert len(list(tmp_path.rglob("manifest.json"))) == 3


@pytest.mark.parametrize("damage", ["truncate", "flip_byte", "delete_file", "garble_manifest"])
def test_a_corrupted_entry_is_detected_and_rebuilt(table_room, tmp_path, damage):
    first = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    entry = tmp_path / first.cache_uri.split(str(tmp_path), 1)[1].lstrip("/")
    sdf_file = entry / "sdf.parquet"
    if damage == "truncate":
        sdf_file.write_bytes(sdf_file.read_bytes()[: sdf_file.stat().st_size // 2])
    elif damage == "flip_byte":
        data = bytearray(sdf_file.read_bytes())
        data[len(data) // 2] ^= 0xFF
        sdf_file.write_bytes(bytes(data))
    elif damage == "delete_file":
        (entry / "bps.parquet").unlink()
    else:
        (entry / "manifest.json").write_text("{not json")
    with pytest.raises(CacheCorruptError):
        SceneCache(str(tmp_path)).load(first.scene_digest, FAST)
    rebuilt = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    assert not rebuilt.cache_hit
    assert_same(first, rebuilt)
    assert preprocess_scene(table_room, FAST, cache_root=tmp_path).cache_hit


def test_a_write_that_dies_half_way_leaves_no_entry(table_room, tmp_path, monkeypatch):
    import fsspec.implementations.local as local

    real_mv = local.LocalFileSystem.mv
    calls = []

    def dying_mv(self, path1, path2, **kwargs):
        calls.append(path2)
        if len(calls) == 2:
            raise OSError("disk full")
        return real_mv(self, path1, path2, **kwargs)

    monkeypatch.setattr(local.LocalFileSystem, "mv", dying_mv)
    with pytest.raises(OSError, match="disk full"):
        preprocess_scene(table_room, FAST, cache_root=tmp_path)
    monkeypatch.undo()
    assert not list(tmp_path.rglob("manifest.json"))
    assert not [p for p in tmp_path.rglob("*.tmp-*")], "the staging folder must be cleaned up"
    result = preprocess_scene(table_room, FAST, cache_root=tmp_path)
    assert not result.cache_hit
    assert preprocess_scene(table_room, FAST, cache_root=tmp_path).cache_hit


def test_cli_second_run_is_a_cache_hit_and_says_so(table_room, tmp_path):
    cmd = [sys.executable, "-m", "scenemotion.cli", "preprocess", str(table_room), "--cache", str(tmp_path),
           "--voxel", "0.1"]
    first = subprocess.run(cmd, capture_output=True, text=True, check=True)
    second = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "computed" in first.stdout and "cache hit" not in first.stdout
    assert "cache hit" in second.stdout
    for out in (first.stdout, second.stdout):
        assert "walkable area" in out and "grid shape" in out and "scene digest" in out


def test_float_grids_are_stored_with_zstd_and_byte_stream_split_and_no_dictionary(table_room, tmp_path):
    import pyarrow.parquet as pq

    preprocess_scene(table_room, FAST, cache_root=tmp_path)
    for name in ("sdf.parquet", "maps.parquet", "bps.parquet"):
        meta = pq.ParquetFile(next(tmp_path.rglob(name))).metadata.row_group(0)
        columns = [meta.column(i) for i in range(meta.num_columns)]
        grids = [c for c in columns if c.path_in_schema.endswith(".list.element") and c.physical_type == "FLOAT"]
        assert grids, name
        for c in grids:
            assert c.compression == "ZSTD" and "BYTE_STREAM_SPLIT" in c.encodings, (name, c.path_in_schema)
        assert not any(c.has_dictionary_page for c in columns), name
