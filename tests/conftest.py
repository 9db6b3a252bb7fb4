"""Shared fixtures: small rooms built from closed boxes with trimesh, written to real mesh files."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

# Prefect reads its home when it is imported: isolate every test session's Prefect state (database,
# results, the server this suite starts) before any test module imports it, and ignore a developer's API.
_STATE = Path(tempfile.mkdtemp(prefix="scenemotion-test-state-"))
os.environ["SCENEMOTION_STATE"] = str(_STATE)
os.environ["PREFECT_HOME"] = str(_STATE / "prefect")
os.environ["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
os.environ.pop("PREFECT_API_URL", None)
atexit.register(shutil.rmtree, _STATE, ignore_errors=True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import trimesh  # noqa: E402

torch.set_num_threads(2)

REPO = Path(__file__).resolve().parents[1]
SAMPLE_SCENES = REPO / "data" / "scenes"


def box(size, center) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=size).apply_translation(center)


def shell(width: float, depth: float, height: float = 2.4, wall: float = 0.1, floor_z: float = 0.0) -> list:
    """Floor slab (top at floor_z) and four closed walls around [0, width] x [0, depth]."""
    h = height
    return [
        box([width + 2 * wall, depth + 2 * wall, 0.1], [width / 2, depth / 2, floor_z - 0.05]),
        box([wall, depth + 2 * wall, h], [-wall / 2, depth / 2, floor_z + h / 2]),
        box([wall, depth + 2 * wall, h], [width + wall / 2, depth / 2, floor_z + h / 2]),
        box([width, wall, h], [width / 2, -wall / 2, floor_z + h / 2]),
        box([width, wall, h], [width / 2, depth + wall / 2, floor_z + h / 2]),
    ]


def table(center_xy, size=(1.2, 0.8), height=0.75, floor_z=0.0) -> list:
    """A table: 4 cm top and four 5 cm legs."""
    cx, cy = center_xy
    w, d = size
    parts = [box([w, d, 0.04], [cx, cy, floor_z + height - 0.02])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box([0.05, 0.05, height - 0.04], [cx + sx * (w / 2 - 0.05), cy + sy * (d / 2 - 0.05),
                                                           floor_z + (height - 0.04) / 2]))
    return parts


def divider_with_gap(width: float, depth: float, gap: float, height: float = 2.4, wall: float = 0.1) -> list:
    """A wall across the room at y = depth / 2 with a centred door gap of `gap` metres (full height)."""
    side = (width - gap) / 2
    y = depth / 2
    return [box([side, wall, height], [side / 2, y, height / 2]),
            box([side, wall, height], [width - side / 2, y, height / 2])]


def write(parts: list, path: Path) -> Path:
    trimesh.util.concatenate(parts).export(path)
    return path


@pytest.fixture
def table_room(tmp_path: Path) -> Path:
    """A 4 x 3 m room with a 1.2 x 0.8 m table at (2, 1.5)."""
    return write(shell(4.0, 3.0) + table((2.0, 1.5)), tmp_path / "table_room.ply")


@pytest.fixture
def sample_room() -> Path:
    path = SAMPLE_SCENES / "bedroom_0.ply"
    if not path.exists():
        pytest.fail(f"shipped sample room {path} is missing: run `make rooms`")
    return path


def analytic_box_sdf(points: np.ndarray, center, size) -> np.ndarray:
    q = np.abs(points - np.asarray(center)) - np.asarray(size) / 2
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0)
    return outside + inside


@pytest.fixture(scope="session")
def body():
    """The low-resolution Anny body every stage poses (loaded once per test session; tests only read it)."""
    from scenemotion.body import load_body

    return load_body("anny", "lowres")


@pytest.fixture(scope="module")
def prefect_server():
    """A real local Prefect server, started the way `scenemotion collection` starts one, for one test module."""
    runtime = pytest.importorskip("flows.runtime")
    srv = runtime.api_server()
    with runtime.prefect_api(srv):
        yield srv
    srv.stop()


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory) -> tuple[Path, Path]:
    """(corpus folder, scene cache) of a 2-room corpus, 15 s of people per room (one room in the test split)."""
    from scenemotion.config import CorpusConfig
    from scenemotion.datasets.corpus.build import build_corpus

    root = tmp_path_factory.mktemp("tiny_corpus")
    build_corpus(CorpusConfig(rooms=2, minutes_per_room=0.25, episode_s=15.0, mocap=False, kinds=("bedroom", "living")),
                 root / "corpus", cache_root=root / "cache")
    return root / "corpus", root / "cache"
