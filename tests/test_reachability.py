"""Reachable anchors (issue 15): a seat no body can reach is no candidate, connectors from off-grid anchors are
collision-checked, a room with no reachable place for an action says which and why, and `action@target`
restricts an anchor to the furniture it names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scenemotion.config import DEFAULT_POPULATE
from scenemotion.datasets.rooms import make_room
from scenemotion.errors import NoPlacementError, ScenemotionError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.layout import load_furniture
from scenemotion.pipeline import load_pipeline_models, populate
from scenemotion.planning.plan import Planner

from conftest import box, shell, write

CONFIG = DEFAULT_POPULATE.replace(glb=False, preview=False)
SEALED = (4.0, 2.0)  # centre of the closed box of walls with a chair inside
FREE_CHAIR = (1.2, 2.0)


def chair(center_xy, facing_y: float = -1.0) -> list:
    """A 0.45 m seat with a backrest behind it (the sitter faces `facing_y` along y)."""
    x, y = center_xy
    return [box([0.45, 0.45, 0.45], [x, y, 0.225]),
            box([0.45, 0.06, 0.45], [x, y - facing_y * 0.21, 0.675])]


def closed_box(center_xy, side: float = 1.1, height: float = 2.0, wall: float = 0.08) -> list:
    """Four walls around a square, no door."""
    x, y = center_xy
    h = side / 2
    return [box([side + wall, wall, height], [x, y - h, height / 2]), box([side + wall, wall, height], [x, y + h, height / 2]),
            box([wall, side + wall, height], [x - h, y, height / 2]), box([wall, side + wall, height], [x + h, y, height / 2])]


@pytest.fixture(scope="module")
def models():
    return load_pipeline_models(CONFIG)


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    d = tmp_path_factory.mktemp("reach")
    both = write(shell(6.0, 4.0) + chair(FREE_CHAIR) + chair(SEALED) + closed_box(SEALED), d / "two_chairs.ply")
    only_sealed = write(shell(6.0, 4.0) + chair(SEALED) + closed_box(SEALED), d / "sealed_chair.ply")
    return both, only_sealed, d / "cache"


def _inside_box(xy: np.ndarray, center=SEALED, half: float = 0.55) -> np.ndarray:
    return (np.abs(np.asarray(xy)[..., 0] - center[0]) < half) & (np.abs(np.asarray(xy)[..., 1] - center[1]) < half)


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_chair_sealed_in_walls_is_no_candidate_and_no_path_goes_through_a_wall(rooms, models) -> None:
    both, _, cache = rooms
    for seed in range(3):
        res = populate(both, ("stand", "sit"), 1, seed, CONFIG, cache_root=str(cache), models=models)
        sample = res.samples[0]
        sit = list(sample.anchors.actions).index("sit")
        assert np.linalg.norm(sample.anchors.contact_xy[0, sit] - FREE_CHAIR) < 0.5  # the chair a body can reach
        assert not _inside_box(sample.final.transl[:, :2]).any()  # the pelvis never enters the closed box


def test_a_seat_inside_walls_has_no_approach_but_one_in_the_open_has(rooms) -> None:
    both, _, cache = rooms
    pre = preprocess_scene(both, CONFIG.preprocess, cache_root=cache)
    approaches = Planner(pre, CONFIG.plan).approaches
    region = approaches.largest_component()
    assert approaches.find(np.array(SEALED), None, region) is None
    assert approaches.find(np.array(FREE_CHAIR), None, region) is not None


def test_a_room_whose_only_seat_is_out_of_reach_says_so(rooms, models, tmp_path) -> None:
    _, only_sealed, cache = rooms
    with pytest.raises(NoPlacementError, match=r"'sit'.*reach"):
        populate(only_sealed, ("stand", "sit"), 1, 0, CONFIG, out=tmp_path, cache_root=str(cache), models=models)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["scenes"]["sealed_chair"]["status"] == "failed"


@pytest.fixture(scope="module")
def living(tmp_path_factory):
    d = tmp_path_factory.mktemp("living")
    files = make_room("living", 100, d)  # a make-room seed no training corpus used
    return files, d / "cache"


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_a_target_restricts_the_anchor_to_that_furniture(living, models) -> None:
    files, cache = living
    layout = load_furniture(files.furniture)
    import shapely

    chairs = [shapely.Polygon(i.footprint).buffer(0.05) for i in layout.items if i.label == "chair"]
    sofas = [shapely.Polygon(i.footprint).buffer(0.05) for i in layout.items if i.label == "sofa"]
    assert chairs and sofas  # the room has both, so the target decides
    for target, polys in (("chair", chairs), ("sofa", sofas)):
        res = populate(files.mesh, (f"sit@{target}",), 2, 0, CONFIG, cache_root=str(cache), models=models)
        for sample in res.samples:
            xy = shapely.Point(*sample.anchors.contact_xy[0, 0])
            assert any(p.contains(xy) for p in polys), target


def test_an_unknown_target_lists_the_room_s_furniture(living, models) -> None:
    files, cache = living
    with pytest.raises(ScenemotionError, match=r"throne.*(chair|sofa)"):
        populate(files.mesh, ("sit@throne", "stand"), 1, 0, CONFIG, cache_root=str(cache), models=models)
