"""Per-sample outputs: the animated .glb (room + morph-target body) and the preview PNG."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import matplotlib.figure
import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from scenemotion.body.pose_code import yaw_6d
from scenemotion.config import PreprocessConfig
from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.geometry import preprocess_scene
from scenemotion.render.glb import (
    Z_UP_TO_Y_UP_MATRIX,
    decode_body_animation,
    export_frame_indices,
    read_glb,
    write_animated_glb,
)
from scenemotion.render.preview import write_preview

from conftest import shell, table, write

FPS = 30.0
T = 12


@pytest.fixture(scope="module")
def motion(body) -> dict:
    """T frames walking +x while turning, with a small seeded pose wobble so the mesh deforms non-rigidly."""
    gen = torch.Generator().manual_seed(0)
    pose = body.identity_pose(T) + 0.05 * torch.randn(T, body.pose_dim, generator=gen)
    yaw = torch.linspace(0.0, 1.5, T)
    transl = body.rest_transl.expand(T, 3).clone()
    transl[:, 0] += torch.linspace(0.6, 2.2, T)
    transl[:, 1] += 1.0
    with torch.no_grad():
        out = body(pose, yaw_6d(yaw), transl)
    return {"vertices": out.vertices.numpy().astype(np.float64), "faces": body.faces.numpy(),
            "transl": transl.numpy().astype(np.float64), "orient": yaw_6d(yaw).numpy()}


@pytest.fixture(scope="module")
def room_file(tmp_path_factory) -> Path:
    return write(shell(3.0, 2.5) + table((1.5, 1.8), size=(0.8, 0.5)), tmp_path_factory.mktemp("room") / "room.ply")


@pytest.fixture(scope="module")
def room_mesh(room_file) -> trimesh.Trimesh:
    return trimesh.load(room_file, force="mesh")


@pytest.fixture(scope="module")
def glb(tmp_path_factory, room_mesh, motion) -> Path:
    path = tmp_path_factory.mktemp("glb") / "sample.glb"
    return write_animated_glb(path, room_mesh, motion["faces"], motion["vertices"], FPS)


def _body_primitive(doc: dict) -> dict:
    node = next(n for n in doc["nodes"] if n.get("name") == "body")
    return doc["meshes"][node["mesh"]]["primitives"][0]


@pytest.mark.parametrize("n_frames,with_room", [(T, True), (1, True), (2, False), (3, True), (5, False)])
def test_glb_container_header_chunks_and_alignment(tmp_path, room_mesh, motion, n_frames, with_room):
    # several sizes, so that a missing pad cannot pass by the JSON length being aligned by chance
    path = write_animated_glb(tmp_path / "s.glb", room_mesh if with_room else None, motion["faces"],
                              motion["vertices"][:n_frames], FPS)
    data = path.read_bytes()
    magic, version, length = data[:4], *struct.unpack_from("<II", data, 4)
    assert magic == b"glTF" and version == 2 and length == len(data)
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    raw_json = data[20:20 + json_len]
    doc = json.loads(raw_json)  # the space padding parses as JSON whitespace
    assert raw_json.rstrip(b" ") == raw_json.rstrip()  # padded with spaces only
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0
    assert 20 + json_len + 8 + bin_len == length
    assert doc["asset"]["version"] == "2.0" and doc["buffers"][0]["byteLength"] == bin_len
    for view in doc["bufferViews"]:
        assert view["byteOffset"] % 4 == 0 and view["byteOffset"] + view["byteLength"] <= bin_len
    for acc in doc["accessors"]:
        assert acc.get("byteOffset", 0) % 4 == 0


def test_glb_accessors_counts_and_position_bounds(glb, room_mesh, motion):
    g = read_glb(glb)
    doc, acc = g["json"], g["accessors"]
    n_v, n_f = motion["vertices"].shape[1], len(motion["faces"])
    prim = _body_primitive(doc)
    assert doc["accessors"][prim["attributes"]["POSITION"]]["count"] == n_v
    assert doc["accessors"][prim["indices"]]["count"] == 3 * n_f
    np.testing.assert_array_equal(acc[prim["indices"]].reshape(-1, 3), motion["faces"])
    assert len(prim["targets"]) == T - 1
    normal = acc[prim["attributes"]["NORMAL"]]
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    # every POSITION accessor (base, room and each morph target) carries min/max that bound its data
    positions = [prim["attributes"]["POSITION"]] + [t["POSITION"] for t in prim["targets"]]
    room_node = next(n for n in doc["nodes"] if n.get("name") == "room")
    positions.append(doc["meshes"][room_node["mesh"]]["primitives"][0]["attributes"]["POSITION"])
    for i in positions:
        a = doc["accessors"][i]
        np.testing.assert_allclose(a["min"], acc[i].min(axis=0), atol=1e-7)
        np.testing.assert_allclose(a["max"], acc[i].max(axis=0), atol=1e-7)
    assert doc["accessors"][positions[-1]]["count"] == len(room_mesh.vertices)
    for mesh in doc["meshes"]:
        material = doc["materials"][mesh["primitives"][0]["material"]]
        assert len(material["pbrMetallicRoughness"]["baseColorFactor"]) == 4


def test_base_plus_morph_target_k_is_frame_k(glb, motion):
    g = read_glb(glb)
    doc, acc = g["json"], g["accessors"]
    prim = _body_primitive(doc)
    base = acc[prim["attributes"]["POSITION"]].astype(np.float64)
    np.testing.assert_allclose(base, motion["vertices"][0], atol=1e-5)
    for k in range(1, T):
        frame = base + acc[prim["targets"][k - 1]["POSITION"]]
        np.testing.assert_allclose(frame, motion["vertices"][k], atol=1e-5)
    sampler = doc["animations"][0]["samplers"][0]
    channel = doc["animations"][0]["channels"][0]
    assert channel["target"]["path"] == "weights"
    assert doc["nodes"][channel["target"]["node"]]["name"] == "body"
    np.testing.assert_allclose(acc[sampler["input"]], np.arange(T) / FPS, rtol=1e-6)
    weights = acc[sampler["output"]].reshape(T, T - 1)
    np.testing.assert_array_equal(weights[0], 0.0)
    np.testing.assert_array_equal(weights[1:], np.eye(T - 1))
    # the reader's evaluation of the animation gives the same frames
    times, frames = decode_body_animation(g)
    np.testing.assert_allclose(frames, motion["vertices"], atol=1e-5)
    np.testing.assert_allclose(times, np.arange(T) / FPS, rtol=1e-6)


def test_trimesh_reads_the_glb_upright_after_the_root_rotation(glb, room_mesh, motion):
    scene = trimesh.load(glb, process=False)
    assert set(scene.geometry) == {"room", "body"}
    assert len(scene.geometry["room"].vertices) == len(room_mesh.vertices)
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        world_y_up = trimesh.transform_points(scene.geometry[name].vertices, transform)
        expected = room_mesh.vertices if name == "room" else motion["vertices"][0]
        # glTF world is y-up: undo the rotation (x, y, z) -> (x, z, -y) to get our z-up world back
        np.testing.assert_allclose(world_y_up @ Z_UP_TO_Y_UP_MATRIX, expected, atol=1e-5)
        assert np.allclose(world_y_up[:, 1], expected[:, 2], atol=1e-5)  # height is glTF's +y


def test_stride_and_max_frames_keep_first_last_and_timing(tmp_path, room_mesh, motion):
    full = write_animated_glb(tmp_path / "full.glb", room_mesh, motion["faces"], motion["vertices"], FPS)
    strided = write_animated_glb(tmp_path / "s.glb", room_mesh, motion["faces"], motion["vertices"], FPS, stride=5)
    times, frames = decode_body_animation(read_glb(strided))
    idx = np.array([0, 5, 10, 11])
    np.testing.assert_allclose(times, idx / FPS, rtol=1e-6)
    np.testing.assert_allclose(frames, motion["vertices"][idx], atol=1e-5)
    assert strided.stat().st_size < full.stat().st_size / 2
    capped = write_animated_glb(tmp_path / "c.glb", None, motion["faces"], motion["vertices"], FPS, max_frames=3,
                                normals=False, interpolation="STEP")
    g = read_glb(capped)
    times, frames = decode_body_animation(g)
    assert len(times) == 3 and times[0] == 0 and np.isclose(times[-1], (T - 1) / FPS)
    np.testing.assert_allclose(frames, motion["vertices"][np.rint(times * FPS).astype(int)], atol=1e-5)
    assert [n["name"] for n in g["json"]["nodes"]] == ["world_z_up", "body"]
    assert "NORMAL" not in _body_primitive(g["json"])["attributes"]
    assert g["json"]["animations"][0]["samplers"][0]["interpolation"] == "STEP"
    assert list(export_frame_indices(300, max_frames=100)[[0, -1]]) == [0, 299]


def test_single_frame_glb_is_static(tmp_path, room_mesh, motion):
    path = write_animated_glb(tmp_path / "one.glb", room_mesh, motion["faces"], motion["vertices"][:1], FPS)
    doc = read_glb(path)["json"]
    assert "animations" not in doc and "targets" not in _body_primitive(doc)
    assert len(trimesh.load(path, process=False).geometry["body"].vertices) == motion["vertices"].shape[1]


def test_bad_glb_inputs_raise_and_write_nothing(tmp_path, room_mesh, motion):
    target = tmp_path / "bad.glb"
    nan = motion["vertices"].copy()
    nan[3, 7, 1] = np.nan
    with pytest.raises(BodyInputError, match="NaN"):
        write_animated_glb(target, room_mesh, motion["faces"], nan, FPS)
    with pytest.raises(BodyInputError, match="body_faces"):
        write_animated_glb(target, room_mesh, motion["faces"] + 5000, motion["vertices"], FPS)
    with pytest.raises(ConfigError, match="fps"):
        write_animated_glb(target, room_mesh, motion["faces"], motion["vertices"], 0.0)
    with pytest.raises(ConfigError, match="stride"):
        write_animated_glb(target, room_mesh, motion["faces"], motion["vertices"], FPS, stride=0)
    assert list(tmp_path.iterdir()) == []


# ---- preview -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene(room_file, tmp_path_factory):
    return preprocess_scene(room_file, PreprocessConfig(voxel_m=0.1, bps_points=64),
                            cache_root=tmp_path_factory.mktemp("cache"))


def _preview(path, scene, motion, anchors=(0, 6, T - 1), actions=("stand", "walk", "sit"), **kw):
    return write_preview(path, scene, motion["transl"][:, :2], motion["transl"], motion["vertices"], motion["faces"],
                         np.array(anchors), list(actions), fps=FPS, **kw)


def test_preview_png_is_drawn_with_a_side_view_strip(tmp_path, scene, motion):
    path = _preview(tmp_path / "preview.png", scene, motion, global_orient=motion["orient"], title="sample 0")
    bare = _preview(tmp_path / "bare.png", scene, motion, anchors=(), actions=())
    img = np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255
    h, w = img.shape[:2]
    assert 400 < w < 1500 and 300 < h < 2000
    assert img.std() > 0.05 and len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # not blank
    bare_h = Image.open(bare).size[1]
    assert h > bare_h + 100  # the strip of side views below the map
    strip = img[bare_h:]
    r, g, b = strip[..., 0], strip[..., 1], strip[..., 2]
    body_pixels = (r > 0.4) & (r - b > 0.25) & (g > b) & (r > g)  # the orange body, shaded
    assert body_pixels.sum() > 300
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bare.png", "preview.png"]  # no temp file left


def test_preview_failing_mid_write_leaves_no_file_and_keeps_the_old_one(tmp_path, scene, motion, monkeypatch):
    def broken_savefig(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken_savefig)
    with pytest.raises(RuntimeError, match="disk full"):
        _preview(tmp_path / "p.png", scene, motion)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    good = _preview(tmp_path / "p.png", scene, motion).read_bytes()
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken_savefig)
    with pytest.raises(RuntimeError):
        _preview(tmp_path / "p.png", scene, motion)
    assert (tmp_path / "p.png").read_bytes() == good and [p.name for p in tmp_path.iterdir()] == ["p.png"]


def test_preview_rejects_mismatched_inputs(tmp_path, scene, motion):
    with pytest.raises(ConfigError, match="one action per anchor"):
        _preview(tmp_path / "x.png", scene, motion, anchors=(0, 3), actions=("sit",))
    with pytest.raises(ConfigError, match="anchor_frames"):
        _preview(tmp_path / "x.png", scene, motion, anchors=(T,), actions=("sit",))
    with pytest.raises(BodyInputError, match="transl"):
        write_preview(tmp_path / "x.png", scene, motion["transl"][:, :2], motion["transl"][:-1], motion["vertices"],
                      motion["faces"], np.array([0]), ["sit"])
    assert not (tmp_path / "x.png").exists()
