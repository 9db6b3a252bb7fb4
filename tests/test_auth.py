"""A locked server for teams (issue 16, item 12): Prefect's basic auth on a server beyond loopback, and the
scene root that keeps deployment runs to the scenes under it."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from conftest import REPO, SAMPLE_SCENES

pytest.importorskip("flows.runtime")
from flows.common import collection_request, populate_config  # noqa: E402
from flows.runtime import OrchestrationError, server_auth  # noqa: E402
from flows.scene_root import configured_root, scene_under_root  # noqa: E402
from scenemotion.errors import ConfigError  # noqa: E402


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """root/rooms/a.ply, root/rooms/out -> ../../outside, root/rooms/b.ply -> ../../outside/c.ply, outside/c.ply."""
    (tmp_path / "root" / "rooms").mkdir(parents=True)
    (tmp_path / "outside").mkdir()
    shutil.copy(SAMPLE_SCENES / "bedroom_0.ply", tmp_path / "root" / "rooms" / "a.ply")
    shutil.copy(SAMPLE_SCENES / "bedroom_0.ply", tmp_path / "outside" / "c.ply")
    (tmp_path / "root" / "rooms" / "out").symlink_to(tmp_path / "outside", target_is_directory=True)
    (tmp_path / "root" / "rooms" / "b.ply").symlink_to(tmp_path / "outside" / "c.ply")
    return tmp_path


@pytest.mark.parametrize("scene", ["root/rooms/a.ply", "root/rooms", "root/rooms/*.ply", "root/**/a.ply",
                                   "file://{tmp}/root/rooms/a.ply", "{tmp}/root/rooms/a.ply", "./root/rooms/a.ply"])
def test_scenes_under_the_root_are_accepted_unchanged(tree: Path, scene: str) -> None:
    scene = scene.format(tmp=tree)
    assert scene_under_root(scene, "root", cwd=tree) == scene
    assert scene_under_root(scene, str(tree / "root"), cwd=tree) == scene


@pytest.mark.parametrize("scene, why", [
    ("root/../outside/c.ply", "'..' is not allowed"),
    ("root/rooms/../rooms/a.ply", "'..' is not allowed"),
    ("{tmp}/outside/c.ply", "outside the root"),
    ("/etc/passwd", "outside the root"),
    ("outside/*.ply", "outside the root"),
    ("root/rooms/b.ply", "a symlink leads out of the root"),
    ("root/rooms/out/c.ply", "a symlink leads out of the root"),
    ("root/rooms/out/*.ply", "a symlink leads out of the root"),
    ("s3://bucket/scenes/a.ply", "remote scenes are outside a local scene root"),
])
def test_scenes_leaving_the_root_are_refused_naming_scene_and_root(tree: Path, scene: str, why: str) -> None:
    scene = scene.format(tmp=tree)
    with pytest.raises(ConfigError, match="is refused") as err:
        scene_under_root(scene, "root", cwd=tree)
    assert why in str(err.value) and repr(scene) in str(err.value) and "scene root root" in str(err.value)


def test_a_remote_root_admits_only_uris_below_it() -> None:
    assert scene_under_root("s3://bucket/scenes/a.ply", "s3://bucket/scenes/") == "s3://bucket/scenes/a.ply"
    for scene in ("s3://bucket/scenes-other/a.ply", "s3://bucket/a.ply", "data/scenes/a.ply",
                  "s3://bucket/scenes/../secret/a.ply"):
        with pytest.raises(ConfigError, match="is refused"):
            scene_under_root(scene, "s3://bucket/scenes")


def test_the_scene_root_parameter_may_narrow_the_workers_root_never_widen_it(tree: Path, monkeypatch) -> None:
    monkeypatch.delenv("SCENEMOTION_SCENE_ROOT", raising=False)
    assert configured_root() is None and configured_root("anything") == "anything"
    monkeypatch.setenv("SCENEMOTION_SCENE_ROOT", str(tree / "root"))
    assert configured_root() == str(tree / "root")
    assert configured_root(str(tree / "root" / "rooms")) == str(tree / "root" / "rooms")
    with pytest.raises(ConfigError, match="outside this worker's \\$SCENEMOTION_SCENE_ROOT"):
        configured_root(str(tree))


def test_a_folder_with_a_symlink_out_of_the_root_is_refused_after_discovery(tree: Path) -> None:
    root = str(tree / "root")
    config = populate_config({"preview": False})
    (tree / "root" / "rooms" / "out").unlink()  # leave only the symlinked file b.ply -> outside/c.ply
    with pytest.raises(ConfigError, match="b.ply.*a symlink leads out of the root"):
        collection_request([str(tree / "root" / "rooms")], ["sit,stand"], 1, 0, str(tree / "o"), None, config,
                           scene_root=root)
    (tree / "root" / "rooms" / "b.ply").unlink()
    request = collection_request([str(tree / "root" / "rooms")], ["sit,stand"], 1, 0, str(tree / "o"), None, config,
                                 scene_root=root)
    assert [e.scene_id for e in request.scenes] == ["a"]
    manifest = tree / "root" / "list.txt"
    manifest.write_text(f"{tree / 'outside' / 'c.ply'}\n")  # a manifest inside the root naming a scene outside it
    with pytest.raises(ConfigError, match="c.ply.*outside the root"):
        collection_request([str(manifest)], ["sit,stand"], 1, 0, str(tree / "o"), None, config, scene_root=root)


def test_a_server_beyond_loopback_needs_a_login(monkeypatch) -> None:
    monkeypatch.delenv("PREFECT_SERVER_API_AUTH_STRING", raising=False)
    assert server_auth("127.0.0.1") is None and server_auth("localhost") is None
    for host in ("0.0.0.0", "10.1.2.3", "prefect.example.com"):
        with pytest.raises(OrchestrationError, match=f"--server-host {host}: .*PREFECT_SERVER_API_AUTH_STRING"):
            server_auth(host)
    monkeypatch.setenv("PREFECT_SERVER_API_AUTH_STRING", "no-colon")
    with pytest.raises(OrchestrationError, match="user:password"):
        server_auth("0.0.0.0")
    monkeypatch.setenv("PREFECT_SERVER_API_AUTH_STRING", "team:s3cret")
    assert server_auth("0.0.0.0") == "team:s3cret"


def _status(url: str, auth: str | None) -> int:
    headers = {"Authorization": "Basic " + base64.b64encode(auth.encode()).decode()} if auth else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


@pytest.mark.slow
def test_a_locked_server_refuses_requests_without_the_login_and_a_collection_with_it_completes(tmp_path) -> None:
    """The CLI starts its server on 0.0.0.0 with a login: the API answers 401 without it, and the run (its
    own client and its Dask workers, which get PREFECT_API_AUTH_STRING) completes with it."""
    from test_collection_faults import Cli

    out, auth = tmp_path / "out", "team:s3cret-for-this-test"
    env = {"PREFECT_SERVER_API_AUTH_STRING": auth}
    cli = Cli([str(SAMPLE_SCENES / "bedroom_0.ply"), "--actions", "sit,stand", "--no-optimize", "--no-preview",
               "--no-glb", "--workers", "1", "--server-host", "0.0.0.0", "--out", str(out),
               "--cache", str(tmp_path / "cache")], env=env)
    try:
        api = f"http://127.0.0.1:{cli.ui_port()}/api"
        assert _status(f"{api}/admin/version", None) == 401
        assert _status(f"{api}/admin/version", "team:wrong") == 401
        assert _status(f"{api}/admin/version", auth) == 200
        assert _status(f"{api}/health", None) == 200  # probes stay open
        assert cli.proc.wait(400) == 0, "\n".join(cli.err[-20:])
    finally:
        cli.finish()
    summary = json.loads((out / "collection.json").read_text())
    assert summary["scenes"] == 1 and summary["failed"] == 0
    assert (out / "bedroom_0" / "sit-stand_seed0" / "sample_0" / "motion.npz").is_file()


@pytest.mark.slow
def test_a_client_without_the_login_gets_one_line_and_exit_2(tmp_path) -> None:
    """An existing locked server (PREFECT_API_URL) and no PREFECT_API_AUTH_STRING: one line naming the fix."""
    from flows.runtime import api_server

    env = {**os.environ, "PREFECT_SERVER_API_AUTH_STRING": "team:s3cret"}
    env.pop("PREFECT_API_URL", None)
    old = dict(os.environ)
    os.environ.update(env)
    try:
        server = api_server()
    finally:
        os.environ.clear()
        os.environ.update(old)
    try:
        client_env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API_AUTH")}
        proc = subprocess.run([sys.executable, "-m", "scenemotion.cli", "collection",
                               str(SAMPLE_SCENES / "bedroom_0.ply"), "--out", str(tmp_path / "out")], cwd=REPO,
                              env={**client_env, "PREFECT_API_URL": server.url}, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 2, proc.stderr
        [line] = proc.stderr.strip().splitlines()
        assert "HTTP 401" in line and "PREFECT_API_AUTH_STRING" in line and server.url in line
    finally:
        server.stop()


def _pem_pair(folder: Path, name: str) -> tuple[Path, Path]:
    """A self-signed certificate and its key (Dask's `Security.temporary`), written as PEM files."""
    from distributed.security import Security

    sec = Security.temporary()
    cert, key = folder / f"{name}.pem", folder / f"{name}.key"
    cert.write_text(sec.tls_scheduler_cert)
    key.write_text(sec.tls_scheduler_key)
    return cert, key


def test_a_tls_scheduler_is_reached_with_its_certificates_and_refused_with_others(tmp_path) -> None:
    """A real `dask scheduler --protocol tls`: the --dask-tls-* files that fit it pass the check before the run,
    a client certificate it did not sign fails it in one line (exit 2 in the CLI), and tcp:// is refused."""
    import socket
    import time

    from flows.runtime import _free_port, check_scheduler, dask_security

    cert, key = _pem_pair(tmp_path, "cluster")
    other_cert, other_key = _pem_pair(tmp_path, "other")
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", "tls", "--host",
                             "127.0.0.1", "--port", str(port), "--no-dashboard", "--tls-ca-file", str(cert),
                             "--tls-cert", str(cert), "--tls-key", str(key)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert proc.poll() is None and time.monotonic() < deadline, "the TLS scheduler did not start"
            time.sleep(0.2)
        address = f"tls://127.0.0.1:{port}"
        check_scheduler(address, dask_security(str(cert), str(cert), str(key)))
        with pytest.raises(OrchestrationError, match="TLS handshake failed"):
            check_scheduler(address, dask_security(str(cert), str(other_cert), str(other_key)))
        with pytest.raises(OrchestrationError, match=f"use tls://127.0.0.1:{port}"):
            check_scheduler(f"tcp://127.0.0.1:{port}", dask_security(str(cert), str(cert), str(key)))
    finally:
        proc.terminate()
        proc.wait(20)
