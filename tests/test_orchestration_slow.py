"""Slow orchestration checks (CI runs them after the default suite): `train_models` end to end on a tiny
corpus with the embedded (ephemeral) Prefect API, and a collection killed half-way that a rerun resumes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from scenemotion.datasets.rooms import make_room
from scenemotion.digest import sha256_file

from conftest import REPO, SAMPLE_SCENES

pytest.importorskip("prefect")
pytestmark = pytest.mark.slow


def test_train_models_trains_every_network_and_a_rerun_is_cached(tmp_path) -> None:
    from flows.train import train_models
    from scenemotion.config import DEFAULT_POPULATE
    from scenemotion.pipeline import load_pipeline_models

    params = dict(corpus=str(tmp_path / "corpus"), out=str(tmp_path / "ckpt"), cache=str(tmp_path / "cache"),
                  corpus_config={"rooms": 3, "minutes_per_room": 0.25, "episode_s": 15.0, "mocap": False,
                                 "kinds": ["bedroom", "living", "bedroom"], "test_fraction": 0.34},
                  anchors_config={"steps": 30, "batch": 64, "refiner_frames_per_action": 60},
                  mapper_config={"steps": 30, "batch": 64},
                  completion_config={"steps": 5, "batch": 8, "width": 32, "ff": 64, "layers": 1, "heads": 2,
                                     "latent": 8, "warmup_steps": 2, "eval_clips": 8})
    result = train_models(**params)
    ckpt = tmp_path / "ckpt"
    names = {"anchor_pose_cvae", "anchor_place_refiner", "neural_mapper", "completion"}
    assert set(result["checkpoints"]) == names
    for name, rec in result["checkpoints"].items():
        assert rec["sha256"] == sha256_file(ckpt / f"{name}.pt")
        sidecar = json.loads((ckpt / f"{name}.json").read_text())
        assert sidecar["sha256"] == rec["sha256"] and sidecar["corpus_digest"] == result["corpus"]["digest"]
    models = load_pipeline_models(DEFAULT_POPULATE.with_checkpoints(str(ckpt)))
    assert set(models.digests) == names
    mtimes = {p: p.stat().st_mtime_ns for p in ckpt.iterdir()}
    state = train_models(**params, return_state=True)
    assert state.is_completed()
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(flow_run_filter=FlowRunFilter(
            id=FlowRunFilterId(any_=[state.state_details.flow_run_id])))
    assert sorted(r.state.name for r in runs) == ["Cached"] * 4
    assert {p: p.stat().st_mtime_ns for p in ckpt.iterdir()} == mtimes


def _cli(args: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "scenemotion.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def test_a_collection_killed_half_way_resumes_with_finished_rooms_cached(tmp_path) -> None:
    rooms = tmp_path / "rooms"
    rooms.mkdir()
    for name in ("bedroom_0", "living_0"):
        for suffix in (".ply", ".labels.json"):
            shutil.copy(SAMPLE_SCENES / f"{name}{suffix}", rooms / f"{name}{suffix}")
    make_room("office", 2, rooms)
    out, cache = tmp_path / "out", tmp_path / "cache"
    env = {**os.environ, "SCENEMOTION_STATE": str(tmp_path / "state"), "PREFECT_HOME": str(tmp_path / "state" / "p")}
    args = ["collection", str(rooms), "--actions", "sit,stand", "--workers", "1", "--out", str(out),
            "--cache", str(cache), "--no-preview", "--no-glb", "--seed", "1"]
    proc = _cli(args, env)
    deadline = time.monotonic() + 400
    done: list[str] = []
    while time.monotonic() < deadline and proc.poll() is None:
        reports = sorted((p for p in out.glob("*/sit-stand_seed1/report.json")
                          if json.loads(p.read_text()).get("status") == "ok"), key=lambda p: p.stat().st_mtime)
        done = [p.parent.parent.name for p in reports]
        if len(done) >= 2:  # one worker: the first room's export task has surely committed its cache record
            break
        time.sleep(0.2)
    assert len(done) >= 2, "two rooms did not finish before the deadline"
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI, its Dask workers and its Prefect server, mid-collection
    proc.wait()
    time.sleep(1.0)
    second = _cli(args, env)
    log = second.communicate(timeout=600)[0].decode()
    assert second.returncode == 0, log
    summary = json.loads((out / "collection.json").read_text())
    assert summary["failed"] == 0 and summary["scenes"] == 3
    first_done = summary["rooms"][done[0]]["sequences"]["sit-stand_seed1"]["stages"]
    assert all(s["cached"] for s in first_done.values()), first_done
    for room in done[1:]:  # killed maybe between writing its files and recording its export: only that reruns
        stages = summary["rooms"][room]["sequences"]["sit-stand_seed1"]["stages"]
        assert all(s["cached"] for name, s in stages.items() if name != "export"), (room, stages)
    for npz in out.glob("*/sit-stand_seed1/sample_*/motion.npz"):
        with np.load(npz) as f:
            assert np.isfinite(f["joints"]).all()
    assert len(list(out.glob("*/sit-stand_seed1/sample_0/motion.npz"))) == 3
    for table in (out / "frames").rglob("*.parquet"):
        assert pq.read_table(table).num_rows > 0
    report = json.loads((out / "report.json").read_text())
    assert report["summary"] == {"scenes": 3, "failed": 0, "samples": 3}


def test_generate_dataset_makes_its_rooms_when_given_none(prefect_server, tmp_path) -> None:
    from flows.dataset import generate_dataset
    from flows.runtime import run_on_dask

    params = dict(root=str(tmp_path / "datasets"), name="made", rooms=2, room_kinds=["bedroom", "office"],
                  room_seed=4, actions=["sit,stand"], samples=1, seed=0, cache=str(tmp_path / "cache"),
                  config={"optim": {"iterations": 5}, "preview": False, "glb": False})
    state = run_on_dask(generate_dataset, params, workers=2)
    assert state.is_completed(), state.message
    base = tmp_path / "datasets" / "made"
    assert sorted(p.name for p in (base / "rooms").glob("*.ply")) == ["bedroom_4.ply", "office_5.ply"]
    manifest = json.loads((base / (base / "LATEST").read_text().strip() / "manifest.json").read_text())
    assert [s["id"] for s in manifest["inputs"]["scenes"]] == ["bedroom_4", "office_5"]
    assert manifest["counts"]["samples"] == 2 and manifest["counts"]["failed_scenes"] == 0
    assert manifest["metrics"]["non_collision"]["min"] > 0.5
