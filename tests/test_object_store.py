"""Outputs on an object store (`--out <fsspec URI>`): `populate` on `memory://`, a collection and a dataset
version on a real S3-protocol endpoint (moto's server through s3fs) with 2 real Dask workers.

What must hold: every file the run writes is in the store with the bytes of the local mirror, under its
final key (no temporary key left), the report lists exactly what is there (a rerun with fewer samples
removes the rest), readers open the frame table from the store, a rerun on a machine without the mirror
finds every stage's result there, and a dataset's manifest lists every object with its sha256.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import uuid
from pathlib import Path

import fsspec
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from object_store import make_bucket, moto_available, s3_endpoint

from scenemotion.config import DEFAULT_POPULATE
from scenemotion.io.publish import state_mirror
from scenemotion.pipeline import load_pipeline_models, populate

from conftest import SAMPLE_SCENES

ROOM = SAMPLE_SCENES / "bedroom_0.ply"
CHEAP = DEFAULT_POPULATE.replace(optim=DEFAULT_POPULATE.optim.replace(iterations=10), preview=False)
OVERRIDES = {"optim": {"iterations": 10}, "preview": False, "glb": False}


def _store_files(fs, base: str) -> dict[str, str]:
    """Relative key → sha256 of every object under `base`."""
    return {k[len(base) + 1:]: hashlib.sha256(fs.cat_file(k)).hexdigest() for k in fs.find(base)}


def _local_files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*")
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)}


def test_populate_publishes_every_file_to_a_memory_store_and_a_rerun_with_fewer_samples_removes_the_rest(
        tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SCENEMOTION_STATE", str(tmp_path / "state"))  # the mirror lives in its scratch folder
    uri = f"memory://sm-{uuid.uuid4().hex[:8]}/out"
    fs, base = fsspec.core.url_to_fs(uri)
    models = load_pipeline_models(CHEAP)
    populate(ROOM, ("sit", "stand"), 2, 3, CHEAP, out=uri, cache_root=str(tmp_path / "cache"), models=models)
    mirror = state_mirror(uri)
    store = _store_files(fs, base)
    seq = "bedroom_0/sit-stand_seed3"
    for rel in ("report.json", f"{seq}/report.json", f"{seq}/sample_0/motion.npz", f"{seq}/sample_1/motion.glb",
                f"{seq}/sample_1/motion.bvh", "bedroom_0/room.glb", "frames/scene=bedroom_0/sit-stand_seed3.parquet"):
        assert rel in store, (rel, sorted(store))
    assert store == _local_files(mirror)  # the same bytes under the same keys
    assert not [k for k in store if ".tmp-" in k]
    report = json.loads(fs.cat_file(f"{base}/report.json"))
    assert report["summary"] == {"scenes": 1, "failed": 0, "samples": 2}

    populate(ROOM, ("sit", "stand"), 1, 3, CHEAP, out=uri, cache_root=str(tmp_path / "cache"), models=models)
    again = _store_files(fs, base)
    assert not [k for k in again if k.startswith(f"{seq}/sample_1/")]  # the earlier run's second sample is gone
    assert again[f"{seq}/sample_0/motion.npz"] == store[f"{seq}/sample_0/motion.npz"]  # same seed, same bytes
    seq_report = json.loads(fs.cat_file(f"{base}/{seq}/report.json"))
    assert [s["folder"] for s in seq_report["samples"]] == [f"{seq}/sample_0"]
    with fs.open(f"{base}/frames/scene=bedroom_0/sit-stand_seed3.parquet", "rb") as f:
        rows = pq.read_table(f)
    assert set(rows.column("sample").to_pylist()) == {0}
    assert rows.num_rows == seq_report["samples"][0]["metrics"]["frames"]


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A moto S3 server on this machine with one bucket; the environment (also the Dask workers') points at it."""
    reason = moto_available()
    if reason:
        pytest.skip(reason)
    with s3_endpoint(tmp_path_factory.mktemp("moto") / "moto.log") as url:
        make_bucket("scenemotion-out")
        yield url


@pytest.fixture(scope="module")
def s3_collection(s3, prefect_server, tmp_path_factory):
    from flows.collection import run_collection

    rooms = tmp_path_factory.mktemp("s3_rooms")
    for name in ("bedroom_0", "living_0"):
        for suffix in (".ply", ".labels.json"):
            shutil.copy(SAMPLE_SCENES / f"{name}{suffix}", rooms / f"{name}{suffix}")
    scenes = [rooms / "bedroom_0.ply", rooms / "living_0.ply"]
    cache = tmp_path_factory.mktemp("s3_cache")
    uri = "s3://scenemotion-out/collection"
    state, summary = run_collection(scenes, ["sit,stand"], samples=1, seed=5, out=uri, cache=str(cache), workers=2,
                                    config=OVERRIDES)
    return state, summary, scenes, cache, uri


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_collection_on_s3_publishes_every_output_and_a_rerun_without_the_mirror_is_cached(s3_collection) -> None:
    from flows.collection import run_collection
    from flows.common import local_output

    state, summary, scenes, cache, uri = s3_collection
    assert state.is_completed(), state.message
    fs, base = fsspec.core.url_to_fs(uri, skip_instance_cache=True)
    store = _store_files(fs, base)
    for room in ("bedroom_0", "living_0"):
        for rel in (f"{room}/sit-stand_seed5/report.json", f"{room}/sit-stand_seed5/sample_0/motion.npz",
                    f"{room}/sit-stand_seed5/sample_0/motion.bvh", f"frames/scene={room}/sit-stand_seed5.parquet"):
            assert rel in store, (rel, sorted(store))
    assert {"report.json", "collection.json", "index.html", "index.files/three-viewer.min.js"} <= set(store)
    mirror = local_output(uri)
    assert {k: h for k, h in _local_files(mirror).items() if k in store} == store  # the mirror's bytes
    assert not [k for k in store if ".tmp-" in k]
    report = json.loads(fs.cat_file(f"{base}/report.json"))
    assert report["summary"] == {"scenes": 2, "failed": 0, "samples": 2}
    frames = pads.dataset(f"{base}/frames", filesystem=fs, format="parquet", partitioning="hive").to_table()
    assert frames.num_rows == sum(s["metrics"]["frames"] for sc in report["scenes"].values() for s in sc["samples"])

    shutil.rmtree(mirror)  # another machine: nothing local, the store is the truth
    state2, summary2 = run_collection(scenes, ["sit,stand"], samples=1, seed=5, out=uri, cache=str(cache), workers=2,
                                      config=OVERRIDES)
    assert state2.is_completed() and all(n == {"cached": 2, "computed": 0} for n in summary2["stages"].values())
    assert _store_files(fs, base).keys() == store.keys()


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_dataset_version_on_s3_has_a_manifest_of_every_object_with_its_sha256(s3_collection) -> None:
    from flows.dataset import generate_dataset
    from flows.runtime import run_on_dask

    _, _, scenes, cache, _ = s3_collection
    params = dict(root="s3://scenemotion-out/datasets", name="unit", scenes=[str(s) for s in scenes],
                  actions=["sit,stand"], samples=1, seed=5, cache=str(cache), config=OVERRIDES)
    state = run_on_dask(generate_dataset, params, workers=2)
    assert state.is_completed(), state.message
    fs, base = fsspec.core.url_to_fs("s3://scenemotion-out/datasets/unit", skip_instance_cache=True)
    version = fs.cat_file(f"{base}/LATEST").decode().strip()
    manifest = json.loads(fs.cat_file(f"{base}/{version}/manifest.json"))
    store = _store_files(fs, f"{base}/{version}")
    assert {f["path"]: f["sha256"] for f in manifest["files"]} == {k: h for k, h in store.items()
                                                                    if k != "manifest.json"}
    assert manifest["failures"] == {} and manifest["counts"]["samples"] == 2
    assert manifest["counts"]["frames"] == sum(f["rows"] for f in manifest["files"] if "rows" in f) > 0
