"""deploy/: the deployment files against the flows and the cluster specs against the cluster flows start
(fast), and deploy/prefect.yaml on a real local Prefect server (slow): `prefect deploy --all` registers every
deployment of the file, and a process worker runs one of them (populate-collection, one shipped room) to
Completed.

The worker starts in another folder and the run's scene path is relative to the repository, so the run
finds the room only through the deployment's pull step (`set_working_directory` to `$SCENEMOTION_REPO`).
Docker, Kubernetes and Slurm are not available here: their files are checked for consistency only.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("prefect")
import yaml  # noqa: E402  (a dependency of prefect)

from flows.runtime import dask_runner  # noqa: E402

from conftest import REPO  # noqa: E402

DEPLOY = REPO / "deploy"
PREFECT_FILE = DEPLOY / "prefect.yaml"
PREFECT_FILES = sorted(DEPLOY.glob("prefect*.yaml"))
CONTAINER_FILES = [DEPLOY / "prefect.docker.yaml", DEPLOY / "prefect.k8s.yaml"]
COLLECTION_ENTRYPOINT = "flows/collection.py:populate_collection"
DATASET_ENTRYPOINT = "flows/dataset.py:generate_dataset"
ROOM = "data/scenes/bedroom_0.ply"  # relative: only found when the run's working directory is the repository
# samples and seed stay the deployment's defaults (merged in by the server)
RUN_PARAMS = {"actions": ["sit,stand"], "config": {"optim": {"iterations": 5}, "preview": False, "glb": False}}
RUN_TIMEOUT_S = 360
FINAL = ("COMPLETED", "FAILED", "CRASHED", "CANCELLED")


def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.suffix == ".json" else yaml.safe_load(path.read_text())


def _flow(entrypoint: str):
    module, name = entrypoint.split(":")
    return getattr(importlib.import_module(module.removesuffix(".py").replace("/", ".")), name)


@pytest.mark.parametrize("path", PREFECT_FILES, ids=lambda p: p.name)
def test_every_deployment_passes_parameters_its_flow_accepts(path: Path) -> None:
    spec = _load(path)
    assert spec["deployments"], path
    for d in spec["deployments"]:
        _flow(d["entrypoint"]).validate_parameters(d["parameters"])  # unknown, missing or mistyped: raises
        assert d["work_pool"]["name"], d["name"]
    crons = [s for d in spec["deployments"] for s in d.get("schedules") or [] if s.get("active", True)]
    assert len(crons) == 1 and crons[0]["timezone"] == "UTC", f"{path.name}: one active nightly schedule, in UTC"


def test_deployments_of_different_files_do_not_overwrite_each_other() -> None:
    keys = [(_flow(d["entrypoint"]).name, d["name"]) for path in PREFECT_FILES for d in _load(path)["deployments"]]
    assert len(keys) == len(set(keys)) and len(PREFECT_FILES) == 3


def test_the_local_cluster_spec_is_the_cluster_flows_start(monkeypatch) -> None:
    monkeypatch.delenv("SCENEMOTION_DASK_ADDRESS", raising=False)
    spec = _load(DEPLOY / "dask" / "local.yaml")
    runner = dask_runner(workers=spec["n_workers"])
    kwargs = dict(runner.cluster_kwargs)
    env = kwargs.pop("env")
    assert str(runner.cluster_class).endswith("LocalCluster") or runner.cluster_class.__name__ == "LocalCluster"
    assert {k: v for k, v in spec.items() if k != "env"} == kwargs
    assert spec["env"].items() <= env.items()


def test_kubernetes_workers_run_like_local_ones_and_share_the_output_volume() -> None:
    local = _load(DEPLOY / "dask" / "local.yaml")
    cluster = _load(DEPLOY / "dask" / "kubernetes.yaml")
    [worker] = cluster["spec"]["worker"]["spec"]["containers"]
    [scheduler] = cluster["spec"]["scheduler"]["spec"]["containers"]
    args = worker["args"]
    assert args[args.index("--nthreads") + 1] == str(local["threads_per_worker"])
    assert args[args.index("--memory-limit") + 1] == local["memory_limit"]
    assert [args[i + 1] for i, a in enumerate(args) if a == "--preload"] == local["preload"]
    env = {e["name"]: e["value"] for e in worker["env"]}
    assert local["env"].items() <= env.items() and env["PREFECT_API_URL"].endswith("/api")
    assert scheduler["image"] == worker["image"]
    [mount] = [m["mountPath"] for m in worker["volumeMounts"]]

    k8s = _load(DEPLOY / "prefect.k8s.yaml")
    template = _load(DEPLOY / "k8s-job-template.json")
    [job] = template["job_configuration"]["job_manifest"]["spec"]["template"]["spec"]["containers"]
    assert mount in [m["mountPath"] for m in job["volumeMounts"]]
    variables = k8s["definitions"]["work_pools"]["k8s"]["job_variables"]
    assert set(variables) <= set(template["variables"]["properties"])
    meta = cluster["metadata"]
    assert variables["env"]["SCENEMOTION_DASK_ADDRESS"].startswith(
        f"tcp://{meta['name']}-scheduler.{meta['namespace']}.svc")
    assert variables["env"]["SCENEMOTION_CACHE"] == env["SCENEMOTION_CACHE"]
    for d in k8s["deployments"]:
        for key in ("out", "root"):
            if key in d["parameters"]:
                assert d["parameters"][key].startswith(mount + "/"), (d["name"], key)


@pytest.mark.parametrize("path", CONTAINER_FILES, ids=lambda p: p.name)
def test_container_deployments_run_the_image_of_deploy_dockerfile(path: Path) -> None:
    dockerfile = (DEPLOY / "Dockerfile").read_text()
    workdir = re.findall(r"^WORKDIR\s+(\S+)", dockerfile, re.M)[-1]
    spec = _load(path)
    [build] = spec["build"]
    step = build["prefect_docker.deployments.steps.build_docker_image"]
    assert (REPO / step["dockerfile"]).resolve() == (DEPLOY / "Dockerfile").resolve()
    [pull] = spec["pull"]
    assert pull["prefect.deployments.steps.set_working_directory"]["directory"] == workdir
    [pool] = spec["definitions"]["work_pools"].values()
    assert pool["job_variables"]["image"] == "{{ %s.image }}" % step["id"]
    for d in spec["deployments"]:
        for scene in d["parameters"].get("scenes", []):
            assert (REPO / scene).exists(), f"{d['name']}: {scene} is not in the image"


def test_the_image_copies_what_exists_and_installs_the_runtime_debian_packages() -> None:
    dockerfile = (DEPLOY / "Dockerfile").read_text()
    for line in re.findall(r"^COPY\s+(.+)$", dockerfile, re.M):
        for src in line.split()[:-1]:
            assert (REPO / src).exists(), f"deploy/Dockerfile copies {src}, which is not in the repository"
    script = (REPO / "scripts" / "ensure_system_packages.sh").read_text()
    wanted = re.search(r"^packages=\((.*)\)", script, re.M).group(1).split()
    # CMU clips for building a corpus, the clients the tests open outputs with and the tests' own PostgreSQL
    # (a deployment's database is a server of its own): the image needs none of them
    training_only = {"assimp-testmodels", "blender", "python3-numpy", "chromium", "postgresql"}
    missing = [p for p in wanted if p not in training_only and not re.search(rf"\s{re.escape(p)}(\s|$)", dockerfile)]
    assert not missing, f"deploy/Dockerfile does not install {missing} (scripts/ensure_system_packages.sh needs them)"


def _prefect(*args: str, env: dict[str, str], timeout: float, cwd: Path = REPO) -> subprocess.CompletedProcess:
    """Run the `prefect` CLI of this interpreter; fail the test with its output when it exits non-zero."""
    proc = subprocess.run([sys.executable, "-m", "prefect", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, (f"prefect {' '.join(args)} exited {proc.returncode}:\n"
                                  f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


@pytest.fixture(scope="module")
def server(prefect_server):
    return prefect_server


@pytest.fixture(scope="module")
def spec() -> dict:
    return yaml.safe_load(PREFECT_FILE.read_text())


@pytest.fixture(scope="module")
def deployed(server, spec) -> dict:
    """Create the file's work pool and deploy every deployment of the file, as the README says; name → deployment."""
    from prefect.client.orchestration import get_client

    env = {**os.environ, "PREFECT_API_URL": server.url}
    env.pop("SCENEMOTION_REPO", None)  # the pull step must keep its placeholder, resolved by the worker at run time
    pools = {d["work_pool"]["name"] for d in spec["deployments"]}
    for pool in pools:
        _prefect("work-pool", "create", pool, "--type", "process", "--overwrite", env=env, timeout=120)
    before = PREFECT_FILE.read_bytes()
    _prefect("--no-prompt", "deploy", "--all", "--prefect-file", str(PREFECT_FILE.relative_to(REPO)), env=env,
             timeout=300)
    assert PREFECT_FILE.read_bytes() == before, "prefect deploy rewrote deploy/prefect.yaml"
    with get_client(sync_client=True) as client:
        return {d.name: d for d in client.read_deployments()}


@pytest.mark.slow
def test_every_deployment_of_the_file_is_registered(deployed, spec) -> None:
    assert set(deployed) == {d["name"] for d in spec["deployments"]}
    for want in spec["deployments"]:
        got = deployed[want["name"]]
        assert got.entrypoint == want["entrypoint"]
        assert got.work_pool_name == want["work_pool"]["name"]
        assert got.parameters == want["parameters"]
        assert got.pull_steps == spec["pull"]
        assert "{{ $SCENEMOTION_REPO }}" in str(got.pull_steps)
        assert not got.paused


@pytest.mark.slow
def test_the_dataset_deployment_runs_on_its_cron_schedule(deployed, spec) -> None:
    from prefect.client.orchestration import get_client

    [want] = [d for d in spec["deployments"] if d["entrypoint"] == DATASET_ENTRYPOINT]
    got = deployed[want["name"]]
    [cron] = [s for s in want["schedules"] if "cron" in s]
    assert [(s.schedule.cron, s.schedule.timezone, s.active) for s in got.schedules] == [(cron["cron"], "UTC", True)]
    with get_client(sync_client=True) as client:
        flow = client.read_flow(got.flow_id)
        assert flow.name == "generate-dataset"
        # no scheduled dataset run may start during this test's worker poll
        client.pause_deployment(got.id)
    others = [d for d in deployed.values() if d.id != got.id]
    assert all(not d.schedules for d in others)


@pytest.mark.slow
def test_a_process_worker_runs_the_collection_deployment(deployed, spec, server, tmp_path) -> None:
    from prefect.client.orchestration import get_client

    [want] = [d for d in spec["deployments"] if d["entrypoint"] == COLLECTION_ENTRYPOINT]
    deployment = deployed[want["name"]]
    out, cache = tmp_path / "out", tmp_path / "cache"
    params = {"scenes": [ROOM], "out": str(out), "cache": str(cache), **RUN_PARAMS}
    with get_client(sync_client=True) as client:
        run = client.create_flow_run_from_deployment(deployment.id, parameters=params)

    elsewhere = tmp_path / "worker_cwd"
    elsewhere.mkdir()
    env = {**os.environ, "PREFECT_API_URL": server.url, "SCENEMOTION_REPO": str(REPO),
           "SCENEMOTION_DASK_WORKERS": "1", "OMP_NUM_THREADS": "1"}
    log_path = tmp_path / "worker.log"
    with open(log_path, "wb") as log:
        worker = subprocess.Popen([sys.executable, "-m", "prefect", "worker", "start", "--pool",
                                   deployment.work_pool_name, "--type", "process", "--run-once", "--limit", "1"],
                                  cwd=elsewhere, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        state = _wait_for_final_state(run.id, worker, log_path)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(worker.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            worker.wait(timeout=30)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(worker.pid, signal.SIGKILL)

    assert state.type.value == "COMPLETED", f"{state.type.value}: {state.message}\n{_tail(log_path)}"
    with get_client(sync_client=True) as client:
        finished = client.read_flow_run(run.id)
    assert finished.deployment_id == deployment.id and finished.work_pool_name == deployment.work_pool_name
    assert finished.parameters == {**want["parameters"], **params}
    sample = out / "bedroom_0" / f"sit-stand_seed{want['parameters']['seed']}" / "sample_0"
    motion = sample / "motion.npz"
    assert motion.is_file(), f"no {motion}\n{_tail(log_path)}"
    with np.load(motion) as npz:
        assert list(npz["actions"]) == ["sit", "stand"]
        assert npz["transl"].ndim == 2 and npz["transl"].shape[1] == 3 and len(npz["transl"]) > 30
        assert np.isfinite(npz["transl"]).all()
    assert not (sample / "preview.png").exists()  # the config override reached the stages
    summary = json.loads((out / "collection.json").read_text())
    assert summary["flow_run_id"] == str(run.id) and summary["scenes"] == 1 and summary["failed"] == 0
    assert any(cache.rglob("manifest.json")), "the run did not use the cache it was given"


def _wait_for_final_state(run_id, worker: subprocess.Popen, log_path: Path):
    """Poll the flow run until it is final; fail early when the worker exits first without finishing it."""
    from prefect.client.orchestration import get_client

    deadline = time.monotonic() + RUN_TIMEOUT_S
    with get_client(sync_client=True) as client:
        while True:
            state = client.read_flow_run(run_id).state
            if state is not None and state.type.value in FINAL:
                return state
            if worker.poll() is not None:
                time.sleep(2)  # the last state change may land just after the worker exits
                state = client.read_flow_run(run_id).state
                if state is not None and state.type.value in FINAL:
                    return state
                pytest.fail(f"the worker exited ({worker.returncode}) with the run {state and state.type.value}:\n"
                            f"{_tail(log_path)}")
            if time.monotonic() > deadline:
                pytest.fail(f"the run was still {state and state.type.value} after {RUN_TIMEOUT_S} s:\n"
                            f"{_tail(log_path)}")
            time.sleep(2)


def _tail(path: Path, n: int = 4000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else "(no worker log)"
