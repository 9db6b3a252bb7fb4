"""Procedural furnished rooms: determinism, layout rules, mesh/label consistency, real catalog sizes."""

from __future__ import annotations

import itertools
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from scenemotion.config import DEFAULT_ROOM
from scenemotion.datasets.furniture import (
    DEFAULT_LIBRARY_DIR,
    PrimitiveFurnitureWarning,
    clear_model_cache,
    open_library,
)
from scenemotion.datasets.rooms import ROOM_KINDS, ROOM_LABELS, make_room
from scenemotion.errors import ConfigError, SceneError
from scenemotion.geometry.scene import load_scene
from scenemotion.io.layout import FurnitureLayout, load_furniture

LIBRARY_FILE = DEFAULT_LIBRARY_DIR / f"{DEFAULT_ROOM.library}.sh3f"
SAMPLES = Path(__file__).resolve().parents[1] / "data" / "scenes"
needs_library = pytest.mark.skipif(not LIBRARY_FILE.is_file(),
                                   reason="Debian package sweethome3d-furniture is not installed")


@pytest.fixture(scope="module")
def rooms(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One room of every kind (seed 0) built from the real catalog: name → (files, layout, mesh, labels)."""
    if not LIBRARY_FILE.is_file():
        pytest.skip("Debian package sweethome3d-furniture is not installed")
    out = tmp_path_factory.mktemp("rooms")
    built = {}
    for kind in ROOM_KINDS:
        files = make_room(kind, 0, out)
        mesh = trimesh.load(files.mesh, process=False)
        labels = json.loads(files.labels.read_text())
        built[kind] = (files, load_furniture(files.furniture), mesh, labels)
    return built


def _room_files(files) -> list[Path]:
    return [files.mesh, files.labels, files.furniture]


def _catalog_sizes_cm() -> dict[str, tuple[float, float, float]]:
    """width/depth/height (cm) by short catalog id, read straight from the `.sh3f` properties."""
    with zipfile.ZipFile(LIBRARY_FILE) as z:
        text = z.read("PluginFurnitureCatalog.properties").decode("latin-1")
    fields: dict[str, dict[str, str]] = {}
    for key, n, value in re.findall(r"^(id|width|depth|height)#(\d+)=(.*)$", text, flags=re.M):
        fields.setdefault(n, {})[key] = value.strip()
    return {f["id"].split("#")[-1]: (float(f["width"]), float(f["depth"]), float(f["height"])) for f in fields.values()}


def _to_local(points: np.ndarray, center, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    d = points[:, :2] - np.asarray(center)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], points[:, 2]])


def _from_local(local: np.ndarray, yaw: float) -> np.ndarray:
    """Local x/y offsets rotated back into world directions (no translation)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]])


def _item_vertices(mesh: trimesh.Trimesh, labels: list[int], item) -> np.ndarray:
    """Vertices of the faces with the item's label that lie inside its footprint (a few mm of slack)."""
    label = ROOM_LABELS.index(item.label)
    faces = mesh.faces[np.asarray(labels) == label]
    region = Polygon(item.footprint).buffer(0.005)
    centroids = mesh.vertices[faces].mean(axis=1)
    inside = np.array([region.contains(Point(c[:2])) for c in centroids])
    return mesh.vertices[np.unique(faces[inside])]


# --------------------------------------------------------------------------------------------------


@needs_library
def test_same_seed_gives_byte_identical_files(tmp_path: Path) -> None:
    first = make_room("apartment", 3, tmp_path / "a")
    clear_model_cache()  # rebuild every mesh from the library, not from the in-process cache
    second = make_room("apartment", 3, tmp_path / "b")
    for a, b in zip(_room_files(first), _room_files(second)):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert first.mesh.name == "apartment_3.ply" and not first.used_primitives


@needs_library
def test_different_seeds_give_different_rooms(tmp_path: Path) -> None:
    a, b = make_room("living", 0, tmp_path), make_room("living", 1, tmp_path)
    assert a.mesh.read_bytes() != b.mesh.read_bytes()
    la, lb = load_furniture(a.furniture), load_furniture(b.furniture)
    assert (la.rooms, [i.center for i in la.items]) != (lb.rooms, [i.center for i in lb.items])


def test_footprints_do_not_overlap_and_stay_inside_the_room(rooms: dict) -> None:
    for kind, (_, layout, _, _) in rooms.items():
        _assert_layout_is_clean(kind, layout)


def _assert_layout_is_clean(kind: str, layout: FurnitureLayout) -> None:
    prints = [Polygon(i.footprint) for i in layout.items]
    assert prints, f"{kind}: no furniture"
    for (i, a), (j, b) in itertools.combinations(enumerate(prints), 2):
        assert a.intersection(b).area < 1e-6, f"{kind}: {layout.items[i].id} overlaps {layout.items[j].id}"
    for item, fp in zip(layout.items, prints):
        room = layout.rooms[item.room].polygon().buffer(1e-5)
        assert room.contains(fp), f"{kind}: {item.id} leaves room {item.room}"
        w, d, _ = item.size_m
        assert fp.area == pytest.approx(w * d, rel=1e-4)
        assert np.hypot(*item.front) == pytest.approx(1.0)


def test_labels_cover_every_face_with_known_names(rooms: dict) -> None:
    for kind, (files, layout, mesh, doc) in rooms.items():
        assert doc["format"] == "scenemotion.labels/1" and doc["element"] == "face"
        assert doc["names"] == {str(i): n for i, n in enumerate(ROOM_LABELS)}
        labels = np.asarray(doc["labels"])
        assert len(labels) == len(mesh.faces), kind
        assert set(np.unique(labels)) <= set(range(len(ROOM_LABELS)))
        present = {ROOM_LABELS[i] for i in np.unique(labels)}
        assert {"floor", "wall"} | {i.label for i in layout.items} == present, kind
        # the scene loader reads the sidecar and agrees
        scene = load_scene(files.mesh)
        assert scene.semantics is not None and np.array_equal(scene.semantics.face_labels, labels)


def test_floor_top_is_at_zero_and_walls_reach_wall_height(rooms: dict) -> None:
    _, _, mesh, doc = rooms["bedroom"]
    labels = np.asarray(doc["labels"])
    floor = mesh.vertices[np.unique(mesh.faces[labels == ROOM_LABELS.index("floor")])]
    walls = mesh.vertices[np.unique(mesh.faces[labels == ROOM_LABELS.index("wall")])]
    assert floor[:, 2].max() == pytest.approx(0.0, abs=1e-6)
    assert floor[:, 2].min() == pytest.approx(-DEFAULT_ROOM.floor_thickness_m, abs=1e-6)
    assert walls[:, 2].max() == pytest.approx(DEFAULT_ROOM.wall_height_m, abs=1e-6)
    furniture = mesh.vertices[np.unique(mesh.faces[labels >= ROOM_LABELS.index("bed")])]
    assert furniture[:, 2].min() == pytest.approx(0.0, abs=1e-5)


def test_item_sizes_match_the_catalog(rooms: dict) -> None:
    catalog = _catalog_sizes_cm()
    checked = 0
    for kind, (_, layout, mesh, doc) in rooms.items():
        for item in layout.items:
            assert item.source == "sweethome3d" and item.library == DEFAULT_ROOM.library
            expected = np.asarray(catalog[item.catalog_id]) / 100.0
            np.testing.assert_allclose(item.size_m, expected, rtol=1e-6, err_msg=item.id)
            local = _to_local(_item_vertices(mesh, doc["labels"], item), item.center, item.yaw_rad)
            extent = local.max(axis=0) - local.min(axis=0)
            np.testing.assert_allclose(extent, expected, rtol=0.02, err_msg=f"{kind} {item.id} mesh bbox")
            checked += 1
    assert checked >= 20


def test_each_model_is_decimated_to_the_face_budget() -> None:
    if not LIBRARY_FILE.is_file():
        pytest.skip("Debian package sweethome3d-furniture is not installed")
    library = open_library(None, DEFAULT_ROOM.library)
    try:
        bed = library.model("bed1", 800)  # the OBJ has 45k faces
        assert 600 <= len(bed.faces) <= 800
        np.testing.assert_allclose(bed.vertices.max(0) - bed.vertices.min(0), (1.407, 2.08, 0.955), rtol=1e-9)
    finally:
        library.close()


def test_chair_and_sofa_backs_are_behind_their_front(rooms: dict) -> None:
    """The backrest (headboard) — what rises well above the seat in the middle third — is behind `front`."""
    seats = 0
    for _, (_, layout, mesh, doc) in rooms.items():
        for item in layout.items:
            if item.label not in ("chair", "sofa", "bed") or item.surface_height_m is None:
                continue
            local = _to_local(_item_vertices(mesh, doc["labels"], item), item.center, item.yaw_rad)
            back = local[(local[:, 2] > item.surface_height_m + 0.15) & (np.abs(local[:, 0]) < item.size_m[0] / 6)]
            along_front = (_from_local(back, item.yaw_rad)) @ np.asarray(item.front)
            assert len(back) > 0 and along_front.mean() < -0.2 * item.size_m[1], \
                f"{item.id} ({item.catalog_id}) faces backwards"
            seats += 1
    assert seats >= 8


def test_beds_sofas_and_storage_have_their_backs_to_a_wall(rooms: dict) -> None:
    for kind, (_, layout, _, _) in rooms.items():
        for item in layout.items:
            if item.label not in ("bed", "sofa", "storage"):
                continue
            back = np.asarray(item.center) - np.asarray(item.front) * item.size_m[1] / 2
            walls = layout.rooms[item.room].polygon().exterior
            assert walls.distance(Point(back)) < 0.05, f"{kind}: {item.id} stands away from the walls"


def test_dining_chairs_face_the_table(rooms: dict) -> None:
    _, layout, _, _ = rooms["dining"]
    table = next(i for i in layout.items if i.label == "table")
    chairs = [i for i in layout.items if i.label == "chair"]
    assert 4 <= len(chairs) <= 6
    for chair in chairs:
        to_table = np.asarray(table.center) - np.asarray(chair.center)
        assert np.dot(chair.front, to_table / np.linalg.norm(to_table)) > 0.7, chair.id
        assert Polygon(chair.footprint).distance(Polygon(table.footprint)) < 0.15


def test_seats_and_beds_are_reachable_from_the_door(rooms: dict) -> None:
    """A 0.2 m-radius disc can walk from inside each door to the front of every sofa and bed."""
    for kind, (_, layout, _, _) in rooms.items():
        floor = unary_union([r.polygon() for r in layout.rooms] + [_door_passage(d) for d in layout.doors])
        free = floor.buffer(-0.2, join_style="mitre")
        free = free.difference(unary_union([Polygon(i.footprint).buffer(0.2) for i in layout.items]))
        pieces = list(getattr(free, "geoms", [free]))
        door = layout.doors[0]
        inside = np.asarray(door.center) + (0.5 * np.array([0, 1]) if door.axis == "y" else 0.5 * np.array([1, 0]))
        if not free.contains(Point(inside)):
            inside = np.asarray(door.center) - (inside - np.asarray(door.center))
        walkway = next(p for p in pieces if p.contains(Point(inside)))
        assert walkway.area > 0.25 * sum(r.polygon().area for r in layout.rooms), kind
        for item in layout.items:
            if item.label in ("bed", "sofa"):
                spot = np.asarray(item.center) + np.asarray(item.front) * (item.size_m[1] / 2 + 0.3)
                assert walkway.contains(Point(spot)), f"{kind}: cannot reach {item.id}"


def _door_passage(door) -> Polygon:
    """The gap in the wall: door width along the wall, a little more than the wall thickness across."""
    half_w, half_t = door.width_m / 2, DEFAULT_ROOM.wall_thickness_m / 2 + 0.01
    (x, y) = door.center
    return box(x - half_t, y - half_w, x + half_t, y + half_w) if door.axis == "x" else box(
        x - half_w, y - half_t, x + half_w, y + half_t)


def test_apartment_door_gap_is_open_and_the_wall_beside_it_is_not(rooms: dict) -> None:
    import open3d as o3d

    files, layout, mesh, _ = rooms["apartment"]
    door = next(d for d in layout.doors if d.axis == "x" and d.center[0] > 1.0)  # the shared wall
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    start = door.center[0] - DEFAULT_ROOM.wall_thickness_m / 2 - 0.05

    def hit(y: float, z: float) -> float:
        ray = o3d.core.Tensor([[start, y, z, 1.0, 0.0, 0.0]], dtype=o3d.core.Dtype.Float32)
        return float(scene.cast_rays(ray)["t_hit"].numpy()[0])

    through = DEFAULT_ROOM.wall_thickness_m + 0.1
    assert hit(door.center[1], 1.0) > through  # open at 1 m
    assert hit(door.center[1], 2.3) < through  # lintel above door_height_m
    assert hit(door.center[1] + door.width_m / 2 + 0.2, 1.0) < through  # wall beside the door
    assert hit(door.center[1] - door.width_m / 2 - 0.2, 1.0) < through


@pytest.mark.parametrize("library_file", [None, b"not a zip file"], ids=["missing", "corrupt"])
def test_missing_or_unreadable_library_falls_back_to_primitives(tmp_path: Path, library_file) -> None:
    if library_file is not None:
        (tmp_path / f"{DEFAULT_ROOM.library}.sh3f").write_bytes(library_file)
    with pytest.warns(PrimitiveFurnitureWarning, match="sweethome3d-furniture"):
        files = make_room("dining", 2, tmp_path / "out", library_dir=tmp_path)
    assert files.used_primitives
    layout = load_furniture(files.furniture)
    assert {i.source for i in layout.items} == {"primitive"}
    assert sum(i.label == "chair" for i in layout.items) >= 4
    _assert_layout_is_clean("dining (primitives)", layout)
    mesh = trimesh.load(files.mesh, process=False)
    assert len(json.loads(files.labels.read_text())["labels"]) == len(mesh.faces)


def test_unknown_kind_raises_config_error_naming_the_kinds(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        make_room("kitchen", 0, tmp_path)
    assert "kitchen" in str(err.value)
    assert all(kind in str(err.value) for kind in ROOM_KINDS)
    assert not list(tmp_path.iterdir())


def test_load_furniture_rejects_other_formats(tmp_path: Path) -> None:
    path = tmp_path / "x.furniture.json"
    path.write_text(json.dumps({"format": "something/9"}))
    with pytest.raises(SceneError, match="something/9"):
        load_furniture(path)


@pytest.mark.parametrize("name", ["living_0", "bedroom_0", "apartment_0"])
def test_shipped_sample_rooms_are_small_and_furnished(name: str) -> None:
    ply = SAMPLES / f"{name}.ply"
    if not ply.is_file():
        pytest.skip("sample rooms not generated (scripts/make_sample_rooms.py)")
    assert ply.stat().st_size < 2_000_000
    layout = load_furniture(SAMPLES / f"{name}.furniture.json")
    labels = {i.label for i in layout.items}
    assert labels & {"chair", "sofa"}
    if not name.startswith("living"):
        assert "bed" in labels
    licenses = (SAMPLES / "LICENSES.md").read_text()
    assert all(i.catalog_id in licenses and i.creator in licenses for i in layout.items)
