"""Issue 16: bad input and faults get a clear one-line error naming the input and the fix, and nothing
half-written — or a correct result. One test (or a few) per case."""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import shutil
from pathlib import Path

import pytest
import torch

from scenemotion.errors import CheckpointError, ScenemotionError

REPO = Path(__file__).resolve().parents[1]
CHECKPOINTS = REPO / "data" / "checkpoints"


# --- checkpoints: verified against the sidecar, never unpickled with code ------------------------------

def _copy_mapper(tmp_path: Path) -> Path:
    out = tmp_path / "ckpt"
    out.mkdir()
    for ext in (".pt", ".json"):
        shutil.copy(CHECKPOINTS / f"neural_mapper{ext}", out / f"neural_mapper{ext}")
    return out


def test_flipped_bytes_in_a_checkpoint_are_refused_naming_the_file(tmp_path):
    from scenemotion.planning.mapper import load_mapper
    ckpt = _copy_mapper(tmp_path)
    pt = ckpt / "neural_mapper.pt"
    data = bytearray(pt.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = bytes(b ^ 0xFF for b in data[middle:middle + 4096])
    pt.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"neural_mapper\.pt: sha256 .* does not match its sidecar") as err:
        load_mapper(ckpt)
    assert "SCENEMOTION_ALLOW_EDITED_CHECKPOINTS" in str(err.value)


def test_a_deliberately_edited_checkpoint_loads_when_allowed(tmp_path, monkeypatch):
    from scenemotion.planning.mapper import load_mapper
    ckpt = _copy_mapper(tmp_path)
    pt = ckpt / "neural_mapper.pt"
    blob = torch.load(pt, weights_only=True)
    first = next(iter(blob["state"]))
    blob["state"][first] = torch.zeros_like(blob["state"][first])
    torch.save(blob, pt)
    with pytest.raises(CheckpointError, match="does not match its sidecar"):
        load_mapper(ckpt)
    monkeypatch.setenv("SCENEMOTION_ALLOW_EDITED_CHECKPOINTS", "1")
    model, sha = load_mapper(ckpt)
    assert sha == hashlib.sha256(pt.read_bytes()).hexdigest()
    assert float(model.state_dict()[first].abs().sum()) == 0.0


def test_a_checkpoint_without_its_sidecar_is_refused(tmp_path):
    from scenemotion.planning.mapper import load_mapper
    ckpt = _copy_mapper(tmp_path)
    (ckpt / "neural_mapper.json").unlink()
    with pytest.raises(CheckpointError, match="has no sidecar neural_mapper.json"):
        load_mapper(ckpt)


class _TouchOnLoad:
    """Unpickling this object creates a file: what a hostile checkpoint would do."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.touch, (self.target,))


def test_a_checkpoint_that_would_run_code_is_refused_and_runs_nothing(tmp_path):
    from scenemotion.planning.mapper import load_mapper
    ckpt = _copy_mapper(tmp_path)
    pt = ckpt / "neural_mapper.pt"
    target = tmp_path / "pwned"
    blob = torch.load(pt, weights_only=True)
    blob["payload"] = _TouchOnLoad(target)
    torch.save(blob, pt)
    # the attacker controls the shared folder: the sidecar's sha256 matches the hostile file
    sidecar = json.loads((ckpt / "neural_mapper.json").read_text())
    sidecar["sha256"] = hashlib.sha256(pt.read_bytes()).hexdigest()
    (ckpt / "neural_mapper.json").write_text(json.dumps(sidecar))
    # the payload is live: an unrestricted unpickle would create the file
    assert not target.exists()
    with pytest.raises(CheckpointError, match="refuses to unpickle"):
        load_mapper(ckpt)
    assert not target.exists()


# --- errors cross process boundaries intact -------------------------------------------------------------

def test_every_error_type_survives_pickling_with_its_message_and_fields():
    from scenemotion.errors import (
        NoPlacementError,
        SampleFailuresError,
        SceneError,
        UnknownActionError,
        UnreachableError,
    )
    errors = [SceneError("room.ply", "is empty", "export it again"), NoPlacementError("sit", "room", "no seat", True),
              UnreachableError((1, 2), (3, 4), "blocked"), SampleFailuresError("seq", {0: "boom"}),
              UnknownActionError("fly", ["sit"]), ScenemotionError("plain")]
    for error in errors:
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error) and back.__dict__ == error.__dict__


# --- scenes: the CLI says what is wrong in one line, exit 2, nothing cached -----------------------------

import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from conftest import box, shell, write  # noqa: E402


def _preprocess(scene: Path, cache: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenemotion.cli", "preprocess", str(scene), "--cache", str(cache),
                           *args], capture_output=True, text=True, timeout=300)


def _walls_only(path: Path) -> Path:
    return write(shell(4.0, 3.0)[1:], path)  # the four walls, no floor slab


def _point(path: Path) -> Path:
    mesh = trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False)
    mesh.export(path)
    return path


def _y_up(path: Path) -> Path:
    """The shipped apartment exported y-up: file (x, y, z) = z-up (x, z, −y)."""
    mesh = trimesh.load(REPO / "data" / "scenes" / "apartment_0.ply", process=False)
    v = mesh.vertices
    trimesh.Trimesh(np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), mesh.faces, process=False).export(path)
    return path


BAD_SCENES = {
    "y-up read as z-up": (_y_up, "the file's up axis looks like +y; pass --up y"),
    "empty file": (lambda p: (p.write_bytes(b""), p)[1], "the file is empty"),
    "a directory": (lambda p: (p.mkdir(), p)[1], "is a directory, not a mesh file"),
    "a point": (_point, "collapses onto one point or line"),
    "walls only": (_walls_only, "above the bottom of the scene"),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_a_bad_scene_is_one_line_exit_2_naming_it_and_nothing_is_cached(case, tmp_path):
    make, message = BAD_SCENES[case]
    scene = make(tmp_path / "room.ply")
    cache = tmp_path / "cache"
    result = _preprocess(scene, cache)
    assert result.returncode == 2, result.stderr
    lines = [line for line in (result.stderr + result.stdout).splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0] and str(scene) in lines[0], lines
    assert "Traceback" not in result.stderr
    assert not cache.exists() or not [p for p in cache.rglob("*") if p.is_file()]


def test_walls_only_is_refused_in_the_library_too_while_a_raised_floor_is_kept(tmp_path):
    from scenemotion.errors import NoFloorError
    from scenemotion.geometry import detect_floor_z, load_scene
    walls = load_scene(_walls_only(tmp_path / "walls.ply"))
    with pytest.raises(NoFloorError, match=r"2\.40 m, 2\.40 m above the bottom"):
        detect_floor_z(walls.vertices, walls.faces, walls.path)
    # a room on a 30 cm plinth with a small sump below it: the floor is still near the bottom of the scene
    parts = shell(4.0, 3.0, floor_z=0.3) + [box([0.5, 0.5, 0.3], [1.0, 1.0, 0.15])]
    raised = load_scene(write(parts, tmp_path / "raised.ply"))
    assert detect_floor_z(raised.vertices, raised.faces) == pytest.approx(0.3, abs=1e-6)


# --- scene ids: Unicode kept, never colliding, the same in populate and collection -----------------------

def test_scene_ids_keep_unicode_letters_and_collection_ids_match_populate(tmp_path):
    from scenemotion.ids import scene_id_of
    from scenemotion.pipeline.collection import discover_scenes
    rooms = [tmp_path / "日本.ply", tmp_path / "中国.ply", tmp_path / "my room.ply", tmp_path / "Café.ply"]
    for room in rooms:
        write(shell(4.0, 3.0), room)
    ids = [scene_id_of(r) for r in rooms]
    assert ids == ["日本", "中国", "my_room", "Café"]
    found = {Path(e.path).name: e.scene_id for e in discover_scenes([str(tmp_path)])}
    assert found == {r.name: i for r, i in zip(rooms, ids)}
    assert scene_id_of("..ply") == "scene" and not scene_id_of(".hidden.ply").startswith(".")


# --- the up axis: furniture stands on the floor ---------------------------------------------------------

SIDEWAYS = {  # a z-up scene exported with another up axis, and what the check must say
    "+y": (lambda v: np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), "+y; pass --up y"),
    "-y": (lambda v: np.column_stack([v[:, 0], -v[:, 2], v[:, 1]]), "-y; rotate it"),
    "+x": (lambda v: np.column_stack([v[:, 2], v[:, 1], -v[:, 0]]), "+x; rotate it"),
    "-x": (lambda v: np.column_stack([-v[:, 2], v[:, 1], v[:, 0]]), "-x; rotate it"),
}


@pytest.mark.parametrize("room", ["apartment_0", "bedroom_0", "living_0"])
def test_a_scene_read_with_the_wrong_up_axis_is_refused_and_a_right_one_accepted(room, tmp_path, monkeypatch):
    from scenemotion.errors import SceneError
    from scenemotion.geometry import detect_floor_z, load_scene
    from scenemotion.geometry.scene import y_up_to_z_up
    from scenemotion.geometry.up_axis import check_up_axis
    scene = load_scene(REPO / "data" / "scenes" / f"{room}.ply")
    v, f = scene.vertices, scene.faces
    check_up_axis(v, f, detect_floor_z(v, f), "z", scene.path)  # z-up, read z-up: accepted
    for up_axis, (rotate, message) in SIDEWAYS.items():
        turned = rotate(v)
        floor_z = detect_floor_z(turned, f)
        with pytest.raises(SceneError, match=rf"looks like {re.escape(message)}"):
            check_up_axis(turned, f, floor_z, "z", f"{room}-{up_axis}.ply")
    # the y-up export read with --up y is the scene again: accepted; a z-up file read with --up y is not
    yup = y_up_to_z_up(SIDEWAYS["+y"][0](v))
    check_up_axis(yup, f, detect_floor_z(yup, f), "y", scene.path)
    wrong = y_up_to_z_up(v)
    with pytest.raises(SceneError, match=r"looks like \+z; drop --up y"):
        check_up_axis(wrong, f, detect_floor_z(wrong, f), "y", scene.path)
    monkeypatch.setenv("SCENEMOTION_TRUST_UP_AXIS", "1")  # the way out for a room the check misreads
    check_up_axis(wrong, f, detect_floor_z(wrong, f), "y", scene.path)


def test_a_room_with_too_little_furniture_gives_no_evidence_and_is_accepted(tmp_path):
    from scenemotion.geometry import detect_floor_z, load_scene
    from scenemotion.geometry.up_axis import check_up_axis, up_axis_evidence
    sparse_room = load_scene(write(shell(4.0, 3.0) + [box([1.0, 0.6, 0.45], [1.0, 0.4, 0.225])],
                                   tmp_path / "sparse.ply"))
    v, f = sparse_room.vertices, sparse_room.faces
    evidence = up_axis_evidence(v, f, detect_floor_z(v, f))
    assert evidence.objects == 1 and evidence.on_floor == 1 and not evidence.sideways
    check_up_axis(v, f, detect_floor_z(v, f), "z", sparse_room.path)
