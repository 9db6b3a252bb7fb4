"""Prefect flows on a real Prefect server and a real Dask LocalCluster (2 worker processes).

A collection of 4 rooms (one broken), its cached rerun, reprocessing after a checkpoint is replaced,
a dataset version, and `populate_scene` refreshing a stage whose result file was deleted.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from scenemotion.config import DEFAULT_POPULATE, with_overrides
from scenemotion.datasets.rooms import make_room
from scenemotion.digest import sha256_file
from scenemotion.io.checkpoints import resolve_checkpoint_dir
from scenemotion.pipeline import populate
from scenemotion.planning.mapper import load_mapper, save_mapper

from conftest import SAMPLE_SCENES

flows_collection = pytest.importorskip("flows.collection")
from flows.dataset import generate_dataset  # noqa: E402
from flows.populate_scene import populate_scene  # noqa: E402
from flows.reprocess import run_reprocess  # noqa: E402
from flows.runtime import run_on_dask  # noqa: E402

ACTIONS = ["sit,stand"]
OVERRIDES = {"optim": {"iterations": 10}, "preview": False, "glb": False}
STAGE_NAMES = ("preprocess", "anchors", "planning", "completion", "optimisation", "export")


@pytest.fixture(scope="module")
def rooms(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("rooms")
    for name in ("bedroom_0", "living_0"):
        for suffix in (".ply", ".labels.json"):
            shutil.copy(SAMPLE_SCENES / f"{name}{suffix}", root / f"{name}{suffix}")
    made = make_room("office", 2, root)
    broken = root / "broken.ply"
    broken.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\nnot a mesh\n")
    return [root / "bedroom_0.ply", root / "living_0.ply", made.mesh, broken]


@pytest.fixture(scope="module")
def first(prefect_server, rooms, tmp_path_factory):
    out, cache = tmp_path_factory.mktemp("coll_out"), tmp_path_factory.mktemp("coll_cache")
    state, summary = flows_collection.run_collection(rooms, ACTIONS, samples=1, seed=3, out=str(out),
                                                     cache=str(cache), workers=2, config=OVERRIDES)
    return state, summary, out, cache


def _rerun(rooms, out, cache):
    return flows_collection.run_collection(rooms, ACTIONS, samples=1, seed=3, out=str(out), cache=str(cache),
                                           workers=2, config=OVERRIDES)


def test_a_broken_room_is_reported_and_the_others_finish(first, rooms) -> None:
    state, summary, out, _ = first
    assert state.is_failed() and "1 of 4 rooms failed" in state.message
    assert set(summary["failures"]) == {"broken"} and "UnreadableSceneError" in summary["failures"]["broken"]
    report = json.loads((out / "report.json").read_text())
    assert report["summary"] == {"scenes": 4, "failed": 1, "samples": 3}
    assert report["scenes"]["broken"]["status"] == "failed" and "broken.ply" in report["scenes"]["broken"]["error"]
    for room in rooms[:3]:
        assert report["scenes"][room.stem]["status"] == "ok"
        assert (out / room.stem / "sit-stand_seed3" / "sample_0" / "motion.npz").is_file()
    assert all(n == {"cached": 0, "computed": 3} for n in summary["stages"].values())
    page = (out / "index.html").read_text()  # the dataset browser lists the failed room with its error too
    assert all(room.stem in page for room in rooms[:3]) and "broken.ply" in page


def test_outputs_match_a_direct_library_run_with_the_same_seed(first, rooms, tmp_path) -> None:
    _, _, out, cache = first
    config = with_overrides(DEFAULT_POPULATE, OVERRIDES)
    for room in rooms[:3]:
        populate(room, ("sit", "stand"), 1, 3, config, out=tmp_path, cache_root=str(cache))
        rel = Path(room.stem) / "sit-stand_seed3" / "sample_0" / "motion.npz"
        assert (out / rel).read_bytes() == (tmp_path / rel).read_bytes(), room.stem
        frames = Path("frames") / f"scene={room.stem}" / "sit-stand_seed3.parquet"
        assert pq.read_table(out / frames).equals(pq.read_table(tmp_path / frames))


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_rerun_is_all_cache_hits_and_rewrites_nothing(first, rooms, monkeypatch) -> None:
    """Every stage task a Prefect cache hit. (By default a rerun does not even submit the rooms that are
    finished in the stores — `flows.common.fan_out`; the PostgreSQL test checks that path.)"""
    _, _, out, cache = first
    before = {p: p.stat().st_mtime_ns for p in out.rglob("motion.npz")}
    monkeypatch.setenv("SCENEMOTION_RESUBMIT_FINISHED", "1")
    monkeypatch.setenv("SCENEMOTION_STAGE_TAGS", "1")  # stage tasks tagged too (off by default: costs an API call)
    state, summary2 = _rerun(rooms, out, cache)
    assert state.is_failed() and set(summary2["failures"]) == {"broken"}
    assert all(n == {"cached": 3, "computed": 0} for n in summary2["stages"].values())
    assert {p: p.stat().st_mtime_ns for p in out.rglob("motion.npz")} == before  # nothing rewritten
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[summary2["flow_run_id"]])))
    stage_runs = [r for r in runs if r.name.split(" · ")[0] in STAGE_NAMES]
    good = [r for r in stage_runs if r.state.name != "Failed"]
    assert len(good) == 3 * len(STAGE_NAMES) and all(r.state.name == "Cached" for r in good)
    for r in good:
        stage, room, _ = r.name.split(" · ")
        assert {f"room:{room}", f"stage:{stage}", "actions:sit-stand"} <= set(r.tags), r.tags


def test_runs_read_in_the_ui_names_tags_key_log_lines_and_artifacts(first, rooms) -> None:
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        ArtifactFilter,
        ArtifactFilterKey,
        FlowRunFilter,
        FlowRunFilterId,
        LogFilter,
        LogFilterFlowRunId,
        LogFilterTaskRunId,
    )

    _, summary, out, _ = first
    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[summary["flow_run_id"]])))
        by_name = {r.name: r for r in runs}
        for room in ("bedroom_0", "living_0", "office_2"):
            assert {f"room:{room}", "actions:sit-stand"} <= set(by_name[f"room · {room}"].tags)
            for stage in STAGE_NAMES:
                assert f"{stage} · {room} · sit-stand_seed3" in by_name, sorted(by_name)
        key = summary["rooms"]["living_0"]["sequences"]["sit-stand_seed3"]["stages"]["anchors"]["key"]
        logs = client.read_logs(log_filter=LogFilter(task_run_id=LogFilterTaskRunId(
            any_=[by_name["anchors · living_0 · sit-stand_seed3"].id])))
        line = next(m.message for m in logs if m.message.startswith("anchors · living_0"))
        assert f"key {key}" in line and "anchors 2" in line, line  # sit and stand: two anchors placed
        flow_logs = client.read_logs(log_filter=LogFilter(flow_run_id=LogFilterFlowRunId(any_=[summary["flow_run_id"]])))
        table = next(m.message for m in flow_logs if m.message.startswith("collection summary"))
        assert "3 of 4 rooms ok" in table and "optimisation" in table and "failed broken:" in table
        this_run = FlowRunFilter(id=FlowRunFilterId(any_=[summary["flow_run_id"]]))  # the database is shared

        def artifact(key: str) -> str:
            found = client.read_artifacts(artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[key])),
                                          flow_run_filter=this_run)
            assert len(found) == 1, (key, found)
            return found[0].data

        room_art = artifact("room-living-0")
        assert "| sit-stand_seed3 | 0 |" in room_art and str(out) in room_art
        broken = artifact("room-broken")
        assert "## Failed" in broken and "UnreadableSceneError" in broken
        coll = artifact(f"collection-{out.name.replace('_', '-')}")
        assert "3 of 4 rooms ok" in coll and "| broken |" in coll
    assert 2 <= summary["max_in_flight"] <= summary["window"] == 4  # 2 workers: never all rooms at once


def test_the_ui_of_the_started_server_calls_its_own_api_and_shows_the_run(first, prefect_server) -> None:
    """Prefect's UI asks /ui-settings where its API is: it must be this server (not port 4200), so the flow
    run page in headless chromium shows the run and its rooms, not "Can't connect to Server API"."""
    import urllib.request

    _, summary, _, _ = first
    base = prefect_server.url.removesuffix("/api")
    settings = json.loads(urllib.request.urlopen(f"{base}/ui-settings", timeout=10).read())
    assert settings["api_url"] == prefect_server.url
    pytest.importorskip("playwright.sync_api")
    from scripts.prefect_ui_screenshot import CHROMIUM, screenshot

    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (apt-get install chromium)")
    text = screenshot(base, f"/runs/flow-run/{summary['flow_run_id']}", [summary["flow_run"], "living_0"])
    assert "Can't connect" not in text and "Failed" in text  # the run's own state (one broken room), from the API


def _own_copy(first, tmp_path) -> tuple[Path, Path]:
    """This test's copy of the first run's outputs and cache, so no other test sees what it changes."""
    _, _, out, cache = first
    shutil.copytree(out, tmp_path / "out")
    shutil.copytree(cache, tmp_path / "cache")
    return tmp_path / "out", tmp_path / "cache"


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_replacing_one_checkpoint_recomputes_exactly_the_stages_downstream(first, rooms, tmp_path) -> None:
    out, cache = _own_copy(first, tmp_path)
    ckpt = tmp_path / "checkpoints"
    shutil.copytree(resolve_checkpoint_dir("data/checkpoints"), ckpt)
    mapper, _ = load_mapper(ckpt)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in mapper.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g) * p.std().clamp_min(1e-3))
    save_mapper(mapper, ckpt, {"test": "perturbed retrain"})
    old = {r.stem: (out / r.stem / "sit-stand_seed3" / "sample_0" / "motion.npz").read_bytes() for r in rooms[:3]}
    state, report = run_reprocess(rooms, str(ckpt), ACTIONS, samples=1, seed=3, out=str(out), cache=str(cache),
                                  workers=2, config=OVERRIDES)
    assert report["changed_models"] == ["neural_mapper"]
    for room in rooms[:3]:
        rec = report["rooms"][room.stem]["sit-stand_seed3"]
        assert rec["reused"] == ["preprocess", "anchors"]
        assert rec["recomputed"] == ["planning", "completion", "optimisation", "export"]
    assert report["reused"]["anchors"] == 3 and report["recomputed"]["planning"] == 3
    new = {r.stem: (out / r.stem / "sit-stand_seed3" / "sample_0" / "motion.npz").read_bytes() for r in rooms[:3]}
    assert any(new[k] != old[k] for k in old)
    doc = json.loads((out / "report.json").read_text())
    assert doc["scenes"]["bedroom_0"]["sequences"]["sit-stand_seed3"]["digests"]["checkpoints"]["neural_mapper"] \
        == report["checkpoints"]["neural_mapper"]


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_generate_dataset_writes_a_versioned_dataset_and_a_rerun_keeps_the_version(first, rooms, tmp_path) -> None:
    _, _, _, cache = first
    params = dict(root=str(tmp_path / "datasets"), name="unit", scenes=[str(r) for r in rooms[:2]], actions=ACTIONS,
                  samples=1, seed=3, cache=str(cache), config=OVERRIDES)
    state = run_on_dask(generate_dataset, params, workers=2)
    assert state.is_completed(), state.message
    base = tmp_path / "datasets" / "unit"
    version = (base / "LATEST").read_text().strip()
    manifest = json.loads((base / version / "manifest.json").read_text())
    assert manifest["counts"]["scenes"] == 2 and manifest["counts"]["samples"] == 2
    samples = pq.read_table(base / version / "samples.parquet").to_pylist()
    assert {s["scene_id"] for s in samples} == {"bedroom_0", "living_0"}
    frames = sum(pq.read_metadata(base / version / f["path"]).num_rows for f in manifest["files"] if "rows" in f)
    assert frames == manifest["counts"]["frames"] == sum(s["frames"] for s in samples)
    listed = {f["path"]: f["sha256"] for f in manifest["files"]}  # every file of the version, with its sha256
    on_disk = {str(p.relative_to(base / version)) for p in (base / version).rglob("*") if p.is_file()}
    assert set(listed) == on_disk - {"manifest.json"}
    assert all(sha256_file(base / version / p) == h for p, h in listed.items())
    assert manifest["inputs"]["checkpoints"] and len(manifest["inputs"]["scenes"]) == 2
    page = (base / version / "index.html").read_text()  # the dataset browser, written before the manifest
    assert "bedroom_0" in page and "living_0" in page
    again = run_on_dask(generate_dataset, params, workers=2)
    assert again.is_completed()
    assert (base / "LATEST").read_text().strip() == version
    assert json.loads((base / version / "manifest.json").read_text())["created"] == manifest["created"]
    assert sorted(p.name for p in base.iterdir()) == ["LATEST", version]


def test_populate_scene_recomputes_a_stage_whose_result_file_is_gone(first, rooms, tmp_path) -> None:
    _, cache = _own_copy(first, tmp_path)
    room, out = rooms[0], tmp_path / "new_out"
    state = populate_scene(str(room), ACTIONS, 1, 3, str(out), str(cache), OVERRIDES, return_state=True)
    outcome = state.result()
    stages = outcome["sequences"]["sit-stand_seed3"]["stages"]
    assert [s for s, r in stages.items() if not r["cached"]] == ["export"]  # a new output folder, same work
    assert (out / room.stem / "sit-stand_seed3" / "sample_0" / "motion.npz").is_file()
    Path(stages["optimisation"]["uri"].removeprefix("file://")).unlink()
    outcome = populate_scene(str(room), ACTIONS, 1, 3, str(out), str(cache), OVERRIDES, return_state=True).result()
    again = outcome["sequences"]["sit-stand_seed3"]["stages"]
    assert [s for s, r in again.items() if not r["cached"]] == ["optimisation"]
    assert Path(again["optimisation"]["uri"].removeprefix("file://")).is_file()


def test_bad_arguments_fail_the_run_before_any_room_or_cluster_starts(prefect_server, rooms, tmp_path) -> None:
    for kwargs, match in [(dict(actions=["sit,fly"]), "fly"), (dict(actions=ACTIONS, samples=0), "samples=0"),
                          (dict(actions=ACTIONS, config={"optim": {"iterationz": 3}}), "iterationz")]:
        state, summary = flows_collection.run_collection(rooms[:1], out=str(tmp_path / "out"), workers=1,
                                                         **{"samples": 1, **kwargs})
        assert state.is_failed() and match in state.message, state.message
        assert summary["scenes"] == 0 and not (tmp_path / "out").exists()
