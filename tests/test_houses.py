"""Matterport-style houses: a house mesh with `.house` region records is one room unit per region, each
with its label and furniture categories, cropped from the house mesh; a house without regions is one unit.

The house is one of our two-room apartments written in the Matterport3D layout
(`<house>/house_segmentations/<house>.ply` + `<house>.house`), the `.house` text in the documented format.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from scenemotion.config import DEFAULT_POPULATE
from scenemotion.geometry.scene import load_scene
from scenemotion.io.layout import load_furniture
from scenemotion.io.matterport import read_house
from scenemotion.pipeline.collection import discover_scenes
from scenemotion.pipeline.context import scene_file
from scenemotion.pipeline.models import load_pipeline_models
from scenemotion.pipeline.request import CollectionRequest
from scenemotion.pipeline.runner import InProcess, run_room

from conftest import SAMPLE_SCENES

#: our room kinds → Matterport region label codes; our furniture labels → mpcat40 categories
REGION_CODE = {"living": "l", "bedroom": "b"}
CATEGORY = {"sofa": (10, "sofa"), "chair": (3, "chair"), "table": (5, "table"), "bed": (11, "bed"),
            "storage": (7, "cabinet")}


def house_text(furniture_json: Path, wall_height_m: float = 2.6) -> str:
    """The `.house` records of one of our rooms: one region (R, S, V) per room rectangle, the categories (C)
    and one object (O) per piece of furniture, in the field order of Matterport3D's data_organization.md."""
    layout = load_furniture(furniture_json)
    lines = [f"H house l 0 0 {4 * len(layout.rooms)} {len(layout.rooms)} 0 {len(layout.items)} {len(CATEGORY)} "
             f"{len(layout.rooms)} 0 1  0 0 0 0 0  0 0 0 10 10 3  0 0 0 0 0",
             f"L 0 {len(layout.rooms)} - 0 0 0 0 0 0 10 10 3 0 0 0 0 0"]
    for k, room in enumerate(layout.rooms):
        (x0, y0), (x1, y1) = room.min, room.max
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        lines.append(f"R {k} 0 0 0 {REGION_CODE.get(room.kind, 'z')}  {cx} {cy} 0  {x0} {y0} 0 {x1} {y1} "
                     f"{wall_height_m}  {wall_height_m}  0 0 0 0")
    for k, room in enumerate(layout.rooms):
        (x0, y0), (x1, y1) = room.min, room.max
        lines.append(f"S {k} {k} 0 floor  {(x0 + x1) / 2} {(y0 + y1) / 2} 0  0 0 1  {x0} {y0} 0 {x1} {y1} 0  "
                     "0 0 0 0 0")
        for i, (x, y) in enumerate([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]):  # counter-clockwise
            lines.append(f"V {4 * k + i} {k} floor  {x} {y} 0  0 0 1  0 0 0")
    for index, name in sorted(CATEGORY.values()):
        lines.append(f"C {index} {100 + index} {name} {index} {name} 0 0 0 0 0")
    for j, item in enumerate(layout.items):
        x, y = item.center[0], item.center[1]
        room = next(k for k, r in enumerate(layout.rooms) if r.min[0] <= x <= r.max[0] and r.min[1] <= y <= r.max[1])
        cat = CATEGORY.get(item.label, (7, "cabinet"))[0]
        lines.append(f"O {j} {room} {cat}  {x} {y} 0.5  1 0 0  0 1 0  0.5 0.5 0.5  0 0 0 0 0 0 0 0")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def house(tmp_path_factory) -> Path:
    """`<root>/APT1/house_segmentations/APT1.{ply,labels.json,house}` from the shipped apartment."""
    root = tmp_path_factory.mktemp("matterport")
    folder = root / "APT1" / "house_segmentations"
    folder.mkdir(parents=True)
    shutil.copy(SAMPLE_SCENES / "apartment_0.ply", folder / "APT1.ply")
    shutil.copy(SAMPLE_SCENES / "apartment_0.labels.json", folder / "APT1.labels.json")
    (folder / "APT1.house").write_text(house_text(SAMPLE_SCENES / "apartment_0.furniture.json"))
    return root


def test_the_house_file_gives_each_region_its_label_floor_plan_and_categories(house) -> None:
    h = read_house(house / "APT1" / "house_segmentations" / "APT1.house")
    assert [(r.index, r.label) for r in h.regions] == [(0, "living room"), (1, "bedroom")]
    assert h.regions[0].polygon.shape == (4, 2) and h.regions[0].z_max == pytest.approx(2.6)
    assert "bed" in h.categories[1] and "bed" not in h.categories[0] and "sofa" in h.categories[0]


def test_a_house_folder_is_one_scene_per_region_with_its_annotations(house) -> None:
    entries = discover_scenes([house])
    assert [e.scene_id for e in entries] == ["APT1-region0", "APT1-region1"]
    assert [(e.region, e.label) for e in entries] == [(0, "living room"), (1, "bedroom")]
    assert "bed" in entries[1].categories
    assert len({e.path for e in entries}) == 1  # both cut from the one house mesh


def test_a_region_is_cut_from_the_house_with_its_walls_and_labels(house, tmp_path) -> None:
    entries = discover_scenes([house])
    request = CollectionRequest(scenes=tuple(entries), sequences=(("sit", "stand"),), samples=1, seed=0,
                                config=DEFAULT_POPULATE, checkpoints={}, out=str(tmp_path / "out"),
                                cache=str(tmp_path / "cache"), scratch=str(tmp_path / "scratch"))
    rooms = request.rooms()
    files = [scene_file(r) for r in rooms]
    whole = load_scene(entries[0].path)
    living, bedroom = (load_scene(f) for f in files)
    area = lambda sc: float(sc.to_trimesh().area)  # noqa: E731
    assert 0.2 * area(whole) < area(living) < 0.8 * area(whole) and 0.2 * area(whole) < area(bedroom) < area(whole)
    x_split = load_furniture(SAMPLE_SCENES / "apartment_0.furniture.json").rooms[1].min[0]
    assert living.vertices[:, 0].max() < x_split + 0.5 and bedroom.vertices[:, 0].min() > x_split - 0.6
    names = set(bedroom.semantics.names.values())
    assert {"bed", "wall", "floor"} <= names
    assert scene_file(rooms[1]) == files[1]  # cut once: the same file on the next call
    assert files[1].read_bytes() == files[1].read_bytes()


@pytest.mark.slow
def test_each_region_is_populated_and_its_report_carries_the_region(house, tmp_path) -> None:
    entries = discover_scenes([house])
    config = DEFAULT_POPULATE.replace(optim=DEFAULT_POPULATE.optim.replace(iterations=5), preview=False, glb=False)
    models = load_pipeline_models(config)
    request = CollectionRequest(scenes=tuple(entries[1:]), sequences=(("lie", "stand"),), samples=1, seed=0,
                                config=config, checkpoints=dict(models.digests), out=str(tmp_path / "out"),
                                cache=str(tmp_path / "cache"), scratch=str(tmp_path / "scratch"))
    (room,) = request.rooms()
    outcome = run_room(room, InProcess(models))
    assert outcome.status == "ok", outcome.error
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    scene = report["scenes"]["APT1-region1"]
    assert scene["region"]["label"] == "bedroom" and "bed" in scene["region"]["categories"]
    z = np.load(tmp_path / "out" / "APT1-region1" / "lie-stand_seed0" / "sample_0" / "motion.npz")
    x_split = load_furniture(SAMPLE_SCENES / "apartment_0.furniture.json").rooms[1].min[0]
    assert (z["transl"][:, 0] > x_split - 0.3).all()  # the person stays in the bedroom


def test_a_house_without_regions_is_one_scene(house, tmp_path) -> None:
    folder = tmp_path / "H2" / "house_segmentations"
    folder.mkdir(parents=True)
    shutil.copy(house / "APT1" / "house_segmentations" / "APT1.ply", folder / "H2.ply")
    (folder / "H2.house").write_text("H H2 - 0 0 0 0 0 0 0 0 0 0  0 0 0 0 0  0 0 0 1 1 1  0 0 0 0 0\n")
    (entry,) = discover_scenes([tmp_path / "H2"])
    assert entry.region is None and entry.scene_id == "H2"
