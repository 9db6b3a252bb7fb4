"""Scan-like rooms through preprocessing and the whole chain, against their thick originals: the room's free
space of a one-sided, holed, noisy shell is that of the closed room it was scanned from, and `populate`
on the scan keeps people inside the room and on its furniture as on the original.

Rooms use make-room seeds the training corpus never used (it takes seeds 0–9)."""

from __future__ import annotations

import numpy as np
import pytest

from scenemotion.config import DEFAULT_POPULATE, DEFAULT_PREPROCESS, ScanConfig
from scenemotion.datasets.scan import make_scan_room
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.pipeline import load_pipeline_models, populate
from scenemotion.pipeline.quality import frame_measures

FAST = ScanConfig(viewpoints=16, rays_per_viewpoint=40_000, ceiling=False)


def _voxel_agreement(truth, scan) -> float:
    """Share of the original's grid samples farther than 5 cm from both meshes that are free in both or in
    neither."""
    spec = truth.sdf.spec
    pts = np.stack(np.meshgrid(*[spec.axis(d) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
    a, b = truth.sdf.values.reshape(-1), scan.sdf.query(pts)
    far = (np.abs(a) > 0.05) & (np.abs(b) > 0.05)
    return float(((a > 0) == (b > 0))[far].mean())


@pytest.fixture(scope="module")
def bedroom(tmp_path_factory):
    root = tmp_path_factory.mktemp("scan_chain")
    files = make_scan_room("bedroom", 101, root, FAST)
    cache = str(root / "cache")
    return files, preprocess_scene(files.original_mesh, DEFAULT_PREPROCESS, cache_root=cache), \
        preprocess_scene(files.mesh, DEFAULT_PREPROCESS, cache_root=cache), cache


def test_the_scans_inside_and_outside_agree_with_its_thick_original(bedroom) -> None:
    _, truth, scan, _ = bedroom
    assert _voxel_agreement(truth, scan) >= 0.99
    assert scan.floor.walkable_area_m2 == pytest.approx(truth.floor.walkable_area_m2, rel=0.1)


def test_behind_the_scans_walls_is_outside_as_behind_the_thick_walls(bedroom) -> None:
    _, truth, scan, _ = bedroom
    spec = truth.sdf.spec
    pts = np.stack(np.meshgrid(*[spec.axis(d) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
    outside = truth.sdf.region.reshape(-1) == 2
    far = outside & (np.abs(truth.sdf.values.reshape(-1)) > 0.05)
    assert (scan.sdf.region_at(pts[far]) == 2).mean() > 0.98


@pytest.fixture(scope="module")
def living(tmp_path_factory):
    root = tmp_path_factory.mktemp("scan_chain_living")
    files = make_scan_room("living", 102, root, FAST)
    cache = str(root / "cache")
    return files, preprocess_scene(files.original_mesh, DEFAULT_PREPROCESS, cache_root=cache), cache


@pytest.mark.slow
def test_populate_on_the_scan_stays_in_the_room_and_on_its_furniture_as_on_the_original(living) -> None:
    files, truth, cache = living
    config = DEFAULT_POPULATE.replace(glb=False, preview=False)
    models = load_pipeline_models(config)
    results = {name: populate(mesh, ("sit", "lie", "stand"), 1, 0, config, cache_root=cache, models=models)
               for name, mesh in (("thick", files.original_mesh), ("scan", files.mesh))}
    quality = {name: frame_measures(truth, r.samples[0].vertices) for name, r in results.items()}
    for name, q in quality.items():
        assert not q["outside_room"].any(), f"{name}: a body vertex outside the room"
    assert quality["scan"]["non_collision"].mean() >= quality["thick"]["non_collision"].mean() - 0.01
    for name, r in results.items():
        anchors = r.samples[0].anchors
        for i, action in enumerate(anchors.actions):
            if action in ("sit", "lie"):
                ij = truth.floor.cell_of(anchors.contact_xy[0, i])
                top = truth.floor.surface_z[ij[0], ij[1]] - truth.floor.floor_z
                assert 0.3 < top < 1.0, f"{name}: {action} anchor on a surface {top:.2f} m high"
