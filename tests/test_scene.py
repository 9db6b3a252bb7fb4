"""Scene loading: formats, y-up conversion, semantics sidecars, and a clear error for each bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scenemotion.errors import (
    EmptySceneError,
    NonFiniteSceneError,
    SceneNotFoundError,
    SceneScaleError,
    SemanticsError,
    UnreadableSceneError,
)
from scenemotion.geometry import load_scene
from scenemotion.geometry.scene import y_up_to_z_up

from conftest import shell, table, write

CLI = [sys.executable, "-m", "scenemotion.cli"]


@pytest.fixture
def room_mesh() -> trimesh.Trimesh:
    return trimesh.util.concatenate(shell(4.0, 3.0) + table((2.0, 1.5)))


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb", ".off"])
def test_every_supported_format_loads_the_same_geometry(tmp_path, room_mesh, suffix):
    path = tmp_path / f"room{suffix}"
    room_mesh.export(path)
    scene = load_scene(path)
    assert len(scene.faces) == len(room_mesh.faces)
    assert np.allclose(scene.bounds, room_mesh.bounds, atol=1e-5)


def test_y_up_input_loaded_with_up_y_equals_the_z_up_original(tmp_path, room_mesh):
    z_up = write([room_mesh], tmp_path / "z.ply")
    y_up_mesh = room_mesh.copy()
    y_up_mesh.vertices = np.stack([room_mesh.vertices[:, 0], room_mesh.vertices[:, 2], -room_mesh.vertices[:, 1]], 1)
    y_up = write([y_up_mesh], tmp_path / "y.ply")
    a, b = load_scene(z_up), load_scene(y_up, up="y")
    assert np.allclose(a.vertices, b.vertices, atol=1e-6)
    assert np.allclose(y_up_to_z_up(np.array([[0.0, 1.0, 0.0]])), [[0.0, 0.0, 1.0]])


def _sidecar(path: Path, element: str, labels, names=None):
    doc = {"format": "scenemotion.labels/1", "element": element, "names": names or {"0": "floor", "1": "table"},
           "labels": list(map(int, labels))}
    path.with_name(path.stem + ".labels.json").write_text(json.dumps(doc))


def test_per_face_and_per_vertex_semantics_give_the_same_face_labels(tmp_path):
    floor, tbl = trimesh.creation.box([4, 3, 0.1]), trimesh.creation.box([1, 1, 0.5]).apply_translation([0, 0, 1])
    mesh = trimesh.util.concatenate([floor, tbl])
    face_labels = np.r_[np.zeros(len(floor.faces)), np.ones(len(tbl.faces))]
    vertex_labels = np.r_[np.zeros(len(floor.vertices)), np.ones(len(tbl.vertices))]
    a, b = write([mesh], tmp_path / "a.ply"), write([mesh], tmp_path / "b.ply")
    _sidecar(a, "face", face_labels)
    _sidecar(b, "vertex", vertex_labels)
    sa, sb = load_scene(a), load_scene(b)
    assert sa.semantics.face_labels.tolist() == face_labels.astype(int).tolist()
    assert sb.semantics.face_labels.tolist() == sa.semantics.face_labels.tolist()
    assert sa.semantics.name_of(1) == "table"


def test_the_sidecar_enters_the_scene_digest(tmp_path, room_mesh):
    path = write([room_mesh], tmp_path / "room.ply")
    before = load_scene(path).digest
    _sidecar(path, "face", np.zeros(len(room_mesh.faces)))
    assert load_scene(path).digest != before


def _bad_inputs(tmp_path: Path, room_mesh: trimesh.Trimesh) -> dict[str, tuple[Path, type, str]]:
    cases = {}
    cases["missing"] = (tmp_path / "nope.ply", SceneNotFoundError, "no such file")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh\n" * 10)
    cases["unreadable"] = (garbage, UnreadableSceneError, "could not be parsed")
    truncated = tmp_path / "truncated.ply"
    full = tmp_path / "full.ply"
    room_mesh.export(full)
    truncated.write_bytes(full.read_bytes()[:400])
    cases["truncated"] = (truncated, UnreadableSceneError, "could not be parsed")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    cases["empty"] = (empty, EmptySceneError, "no triangles")
    nan = room_mesh.copy()
    nan.vertices[3] = [np.nan, 0, 0]
    cases["nan"] = (write([nan], tmp_path / "nan.ply"), NonFiniteSceneError, "NaN")
    mm = room_mesh.copy().apply_scale(1e-3)
    cases["too small"] = (write([mm], tmp_path / "mm.ply"), SceneScaleError, "not in metres")
    cm = room_mesh.copy().apply_scale(100.0)
    cases["too large"] = (write([cm], tmp_path / "cm.ply"), SceneScaleError, "centimetres")
    flat = trimesh.creation.box([4, 3, 0.0001])
    flat.vertices[:, 2] = 0
    cases["flat"] = (write([flat], tmp_path / "flat.ply"), SceneScaleError, "--up y")
    wrong = tmp_path / "room.txt"
    wrong.write_text("x")
    cases["suffix"] = (wrong, UnreadableSceneError, "unsupported format")
    labelled = write([room_mesh], tmp_path / "labelled.ply")
    _sidecar(labelled, "face", [0, 1, 0])
    cases["sidecar length"] = (labelled, SemanticsError, "labels but the mesh has")
    return cases


def test_each_bad_input_raises_its_own_error_naming_the_file(tmp_path, room_mesh):
    for name, (path, error, words) in _bad_inputs(tmp_path, room_mesh).items():
        with pytest.raises(error) as info:
            load_scene(path)
        assert str(path.parent / path.stem) in str(info.value), name  # the mesh or its sidecar
        assert words in str(info.value), name


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_cli_prints_one_line_exits_2_and_writes_no_cache_entry_for_each_bad_input(tmp_path, room_mesh):
    cache = tmp_path / "cache"
    for name, (path, _, words) in _bad_inputs(tmp_path, room_mesh).items():
        run = subprocess.run([*CLI, "preprocess", str(path), "--cache", str(cache)], capture_output=True, text=True)
        assert run.returncode == 2, (name, run.stderr)
        lines = [line for line in run.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and words in lines[0], (name, run.stderr)
        assert "Traceback" not in run.stderr
    assert not (cache / "scenes").exists() or not any((cache / "scenes").rglob("manifest.json"))


def test_cli_reports_a_scene_without_a_floor_in_one_line_and_caches_nothing(tmp_path):
    ball = write([trimesh.creation.icosphere(subdivisions=3, radius=1.0)], tmp_path / "ball.ply")
    cache = tmp_path / "cache"
    run = subprocess.run([*CLI, "preprocess", str(ball), "--cache", str(cache), "--voxel", "0.1"],
                         capture_output=True, text=True)
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert run.returncode == 2 and len(lines) == 1 and "ball.ply" in lines[0] and "--up y" in lines[0]
    assert not list(cache.rglob("manifest.json")) and not list(cache.rglob("*.parquet"))
