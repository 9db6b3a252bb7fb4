"""Stage 2 path planning: compiled A* against Dijkstra, masks, door gaps, Neural Mapper determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.sparse import csgraph

from scenemotion.config import DEFAULT_PLAN, DEFAULT_PREPROCESS
from scenemotion.datasets.corpus.paths import grid_graph
from scenemotion.errors import ConfigError, UnreachableError
from scenemotion.geometry.bps import BPSFeatures
from scenemotion.geometry.floor import FloorMaps
from scenemotion.planning import DIRECTIONS, GridSearch, NeuralMapper, Planner, plan
from scenemotion.planning.plan import region_mask
from scenemotion.planning.smoothing import on_walkable
from scenemotion.planning.train import MapperTrainConfig, fit_mapper

torch.set_num_threads(1)  # small nets: intra-op threads only spin on a shared machine
CELL = 0.05


class _FarSDF:
    def query(self, points: np.ndarray) -> np.ndarray:
        return np.ones(points.shape[:-1])


class _Scene:
    """The few fields of a PreprocessedScene that planning reads."""

    def __init__(self, walkable: np.ndarray, n_bps: int = 64, stride: int = 4, seed: int = 0) -> None:
        nx, ny = walkable.shape
        self.floor = FloorMaps(origin_xy=np.zeros(2), cell_m=CELL, floor_z=0.0,
                               ground_z=np.zeros((nx, ny), np.float32), surface_z=np.zeros((nx, ny), np.float32),
                               clearance=np.ones((nx, ny), np.float32), walkable=walkable)
        self.config = DEFAULT_PREPROCESS
        self.sdf = _FarSDF()
        ii, jj = np.meshgrid(np.arange(stride // 2, nx, stride), np.arange(stride // 2, ny, stride), indexing="ij")
        cells = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.int32)
        rng = np.random.default_rng(seed)
        feats = rng.random((len(cells), n_bps)).astype(np.float32)
        self.bps = BPSFeatures(basis=np.zeros((n_bps, 3), np.float32), radius_m=1.0, cells=cells,
                               centers=np.column_stack([cells * CELL, np.ones(len(cells))]).astype(np.float32),
                               features=feats)


def _room(nx: int = 60, ny: int = 40) -> np.ndarray:
    w = np.zeros((nx, ny), bool)
    w[1:-1, 1:-1] = True
    return w


def _dijkstra(walkable: np.ndarray, s, t, corner_cutting: bool) -> float:
    graph = grid_graph(np.where(walkable, 1.0, np.inf), 1.0).tocoo()
    ny = walkable.shape[1]
    keep = np.ones(len(graph.data), bool)
    if not corner_cutting:
        pi, pj, qi, qj = graph.row // ny, graph.row % ny, graph.col // ny, graph.col % ny
        diag = (pi != qi) & (pj != qj)
        keep = ~diag | (walkable[qi, pj] & walkable[pi, qj])
    from scipy.sparse import csr_matrix
    g = csr_matrix((graph.data[keep], (graph.row[keep], graph.col[keep])), shape=graph.shape)
    return float(csgraph.dijkstra(g, indices=s[0] * ny + s[1])[t[0] * ny + t[1]])


@pytest.mark.parametrize("corner_cutting", [False, True])
def test_astar_length_matches_dijkstra_on_random_grids(corner_cutting: bool) -> None:
    rng = np.random.default_rng(1)
    checked = 0
    for trial in range(30):
        w = rng.random((40, 30)) > 0.3
        cells = np.argwhere(w)
        s, t = cells[rng.integers(len(cells))], cells[rng.integers(len(cells))]
        ref = _dijkstra(w, s, t, corner_cutting)
        path, cost = GridSearch(w, corner_cutting=corner_cutting).search(tuple(s), tuple(t))
        if not np.isfinite(ref):
            assert path is None
            continue
        checked += 1
        assert cost == pytest.approx(ref, abs=1e-6)
        steps = np.abs(np.diff(path, axis=0))
        assert steps.max() <= 1 and (steps.sum(1) > 0).all()
        assert np.hypot(*np.diff(path, axis=0).T).sum() == pytest.approx(ref, abs=1e-6)
        assert w[path[:, 0], path[:, 1]].all()
    assert checked >= 10


def _weighted_dijkstra(w: np.ndarray, m: np.ndarray | None, lam: float, s, t) -> float:
    """Brute-force least cost with edge weights |step| + λ(1 − m[p, k]), no corner cutting."""
    from scipy.sparse import csr_matrix

    from scenemotion.planning.astar import DIRECTIONS
    ny = w.shape[1]
    rows, cols, wts = [], [], []
    for i, j in np.argwhere(w):
        for k, (di, dj) in enumerate(DIRECTIONS):
            qi, qj = i + di, j + dj
            inside = 0 <= qi < w.shape[0] and 0 <= qj < ny and w[qi, qj]
            if inside and (di == 0 or dj == 0 or (w[i + di, j] and w[i, j + dj])):
                rows.append(i * ny + j), cols.append(qi * ny + qj)
                wts.append(np.hypot(di, dj) + (lam * (1 - m[i, j, k]) if m is not None else 0.0))
    g = csr_matrix((wts, (rows, cols)), shape=(w.size, w.size))
    return float(csgraph.dijkstra(g, indices=s[0] * ny + s[1])[t[0] * ny + t[1]])


def test_astar_with_feasibility_is_least_cost() -> None:
    """With m the cost g + λ(1 − m) is still minimised exactly (the extra term keeps octile admissible)."""
    rng = np.random.default_rng(2)
    w = rng.random((25, 20)) > 0.2
    m = rng.random((25, 20, 8)).astype(np.float32)
    cells = np.argwhere(w)
    s, t = cells[0], cells[-1]
    ref = _weighted_dijkstra(w, m, 2.0, s, t)
    path, cost = GridSearch(w).search(tuple(s), tuple(t), m, 2.0)
    assert cost == pytest.approx(ref, rel=1e-6)
    # the reported cost is the cost of the returned cells
    k = [int(np.flatnonzero((DIRECTIONS == d).all(1))[0]) for d in np.diff(path, axis=0)]
    steps = np.hypot(*np.diff(path, axis=0).T) + 2.0 * (1 - m[path[:-1, 0], path[:-1, 1], k])
    assert steps.sum() == pytest.approx(cost, rel=1e-6)


def test_one_search_object_answers_many_mixed_queries_like_fresh_ones() -> None:
    """Buffers are reused across queries (generation stamps, heap left empty): a long mixed sequence of
    queries — with and without m, several λ, unreachable goals in between — each gives the brute-force cost."""
    rng = np.random.default_rng(7)
    w = rng.random((30, 24)) > 0.35
    ms = [None, rng.random((30, 24, 8)).astype(np.float32), rng.random((30, 24, 8)).astype(np.float32)]
    gs = GridSearch(w)
    cells = np.argwhere(w)
    unreachable = 0
    for q in range(40):
        s, t = cells[rng.integers(len(cells))], cells[rng.integers(len(cells))]
        m, lam = ms[q % 3], (0.0, 3.0, 0.7)[q % 3]
        ref = _weighted_dijkstra(w, m, lam, s, t)
        path, cost = gs.search(tuple(s), tuple(t), m, lam)
        if not np.isfinite(ref):
            unreachable += 1
            assert path is None and cost == np.inf
            continue
        assert cost == pytest.approx(ref, rel=1e-7, abs=1e-7)
        assert tuple(path[0]) == tuple(s) and tuple(path[-1]) == tuple(t) and w[path[:, 0], path[:, 1]].all()
    assert unreachable >= 1  # the sequence did cross unreachable queries
    with pytest.raises(ConfigError, match="outside"):
        gs.search((0, 0), (30, 0))
    with pytest.raises(ConfigError, match="shape"):
        gs.search((0, 0), (1, 1), np.zeros((3, 3, 8), np.float32), 1.0)


def _blocked_room() -> np.ndarray:
    w = _room(80, 50)
    w[40, :] = False  # a wall across the room ...
    w[40, 20:26] = True  # ... with one door gap
    return w


@pytest.mark.parametrize("method", ["standard", "neural", "random", "shared"])
def test_paths_stay_on_walkable_cells_and_use_the_only_door(method: str) -> None:
    torch.manual_seed(0)
    scene = _Scene(_blocked_room())
    paths = plan(scene, (0.51, 2.02), (3.49, 0.3), n_paths=3, seed=0, method=method,
                 mapper=NeuralMapper(n_bps=64, hidden=64))
    for p in paths:
        assert on_walkable(scene.floor, p.xy).all()
        ij = scene.floor.cell_of(p.xy)
        in_wall = ij[:, 0] == 40
        assert in_wall.any() and ((ij[in_wall, 1] >= 20) & (ij[in_wall, 1] <= 25)).all()
        assert (p.cells[:, 0] == 40).any() and set(p.cells[p.cells[:, 0] == 40, 1]) <= set(range(20, 26))
        assert np.allclose(p.xy[0], (0.51, 2.02)) and np.allclose(p.xy[-1], (3.49, 0.3))  # exact ends
        assert p.points.shape == (len(p.xy), 4)


def test_paths_never_enter_avoid_regions() -> None:
    scene = _Scene(_room(80, 50))
    box = (1.5, 0.4, 2.5, 2.45)  # a wall of avoid-region with a gap at the top
    free = plan(scene, (0.5, 1.0), (3.5, 1.0), seed=0, method="standard")[0]
    assert (np.abs(free.xy[:, 1] - 1.0) < 0.06).all()  # without it the path is straight
    for method in ("standard", "neural", "random"):
        paths = plan(scene, (0.5, 1.0), (3.5, 1.0), n_paths=3, seed=1, method=method, avoid=[box],
                     mapper=NeuralMapper(n_bps=64, hidden=64))
        for p in paths:
            inside = (p.xy[:, 0] >= 1.5) & (p.xy[:, 0] <= 2.5) & (p.xy[:, 1] >= 0.4) & (p.xy[:, 1] <= 2.45)
            assert not inside.any()
    mask = region_mask(scene.floor, [[(1.0, 1.0), (2.0, 1.0), (1.5, 2.0)]], 0.0)
    assert mask[int(1.5 / CELL), int(1.2 / CELL)] and not mask[int(1.0 / CELL), int(2.0 / CELL)]


def test_neural_paths_differ_across_seeds_and_repeat_for_a_seed() -> None:
    torch.manual_seed(0)
    scene = _Scene(_room(70, 60), seed=3)
    mapper = NeuralMapper(n_bps=64, hidden=64)
    cfg = DEFAULT_PLAN.replace(lam=3.0)
    a = plan(scene, (0.2, 0.2), (3.2, 2.7), n_paths=4, seed=5, config=cfg, mapper=mapper)
    b = plan(scene, (0.2, 0.2), (3.2, 2.7), n_paths=4, seed=5, config=cfg, mapper=mapper)
    c = plan(scene, (0.2, 0.2), (3.2, 2.7), n_paths=4, seed=6, config=cfg, mapper=mapper)
    for p, q in zip(a, b):
        assert np.array_equal(p.xy, q.xy) and np.array_equal(p.cells, q.cells)
    distinct = {p.cells.tobytes() for p in a + c}
    assert len(distinct) >= 3


def test_a_few_training_steps_change_the_paths() -> None:
    torch.manual_seed(0)
    scene = _Scene(_room(70, 60), seed=4)
    mapper = NeuralMapper(n_bps=64, hidden=64)
    cfg = DEFAULT_PLAN.replace(lam=3.0)
    before = [p.cells for p in plan(scene, (0.2, 0.2), (3.2, 2.7), n_paths=3, seed=0, config=cfg, mapper=mapper)]
    # teach it "walk +x" everywhere
    bps = scene.bps.features
    dirs = np.tile(np.array([[1.0, 0.0]], np.float32), (len(bps), 1))
    fit_mapper(bps, dirs, MapperTrainConfig(steps=30, batch=64, lr=3e-3), model=mapper)
    after = [p.cells for p in plan(scene, (0.2, 0.2), (3.2, 2.7), n_paths=3, seed=0, config=cfg, mapper=mapper)]
    assert any(not np.array_equal(x, y) for x, y in zip(before, after))
    # and the learned preference shows: the direction +x (k = 6) is favoured
    m = Planner(scene, cfg, mapper=mapper).neural_m(mapper.sample_latents(1, 0)[0])
    assert m[..., 6].mean() > m[..., 1].mean()


def test_unreachable_goal_names_both_ends() -> None:
    w = _room(60, 40)
    w[30, :] = False  # a wall of unwalkable cells (this scene's SDF does not see it: the ends keep clear of
    scene = _Scene(w)  # it by more than snap_max_m)
    with pytest.raises(UnreachableError, match=r"\(0\.10, 1\.00\).*\(2\.90, 1\.00\)"):
        plan(scene, (0.1, 1.0), (2.9, 1.0), method="standard")
    open_scene = _Scene(_room(60, 40))
    with pytest.raises(UnreachableError, match="avoid-region"):
        plan(open_scene, (0.5, 1.0), (2.5, 1.0), method="standard", avoid=[(1.2, -1.0, 1.4, 5.0)])
    with pytest.raises(UnreachableError, match="within"):
        plan(open_scene, (0.5, 1.0), (40.0, 1.0), method="standard")


def test_off_grid_anchor_connects_on_the_side_it_faces() -> None:
    w = _room(60, 40)
    w[25:35, 15:25] = False  # a "seat" block
    scene = _Scene(w)
    seat = (1.5, 1.0)  # centre of the block (cells 30, 20)
    # anchor yaw 0: front −Y; yaw π: front +Y. The walkable cell it connects to lies within ±60° of the front.
    for yaw, front in ((0.0, np.array([0.0, -1.0])), (np.pi, np.array([0.0, 1.0]))):
        p = plan(scene, seat, (0.3, 1.0), method="standard", start_yaw=yaw)[0]
        first = p.xy[~p.connector][0]
        offset = first - np.array(seat)
        assert offset @ front / np.linalg.norm(offset) >= 0.5 - 1e-9
        assert p.connector[0] and not p.connector[-1]
        assert on_walkable(scene.floor, p.xy[~p.connector]).all()


def test_repeated_queries_on_a_200_grid_reuse_the_buffers_and_give_the_same_route() -> None:
    w = _room(200, 200)
    gs = GridSearch(w)
    first, cost = gs.search((5, 5), (190, 150))
    assert tuple(first[0]) == (5, 5) and tuple(first[-1]) == (190, 150)
    assert np.abs(np.diff(first, axis=0)).max() <= 1 and w[first[:, 0], first[:, 1]].all()
    gs.search((150, 20), (20, 150))  # another query in between must not leave state behind
    again, cost_again = gs.search((5, 5), (190, 150))
    assert np.array_equal(first, again) and cost == cost_again  # speed: benchmarks/planning.py


def test_cli_plan_writes_paths_and_png_and_reports_unreachable(table_room, tmp_path) -> None:
    from typer.testing import CliRunner

    from scenemotion.cli import app

    out = tmp_path / "out"
    cache = str(tmp_path / "cache")
    result = CliRunner().invoke(app, ["plan", str(table_room), "--from", "0.5,1.5", "--to", "3.5,1.5", "--paths", "3",
                                      "--method", "neural", "--seed", "1", "--out", str(out), "--cache", cache])
    assert result.exit_code == 0, result.output
    data = np.load(out / "paths.npz")
    assert data["path_0"].shape[1] == 4 and (out / "paths.png").stat().st_size > 0
    listed = __import__("json").loads((out / "paths.json").read_text())["paths"]
    assert len(listed) == 3
    # the smoothed paths stay collision-free for the body cylinder (SDF along its axis ≥ radius, less a voxel)
    assert all(p["min_clearance_m"] >= 0.2 - 0.05 for p in listed)
    bad = CliRunner().invoke(app, ["plan", str(table_room), "--from", "0.5,1.5", "--to", "30,1.5",
                                   "--method", "standard", "--out", str(out), "--cache", cache])
    assert bad.exit_code == 2 and "no walkable route from (0.50, 1.50) to (30.00, 1.50)" in bad.output


def test_a_plan_goal_inside_furniture_stops_at_the_nearest_walkable_cell_and_says_so(table_room, tmp_path) -> None:
    """`plan --to` the middle of the table (issue 16): the path ends on the nearest walkable cell beside it,
    paths.json keeps the asked-for point and the distance, and no path point lies on the table."""
    import json

    from typer.testing import CliRunner

    from scenemotion.cli import app

    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["plan", str(table_room), "--from", "0.5,1.5", "--to", "2.0,1.5", "--paths", "2",
                                      "--method", "standard", "--out", str(out), "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 0, result.output
    listed = json.loads((out / "paths.json").read_text())["paths"]
    data = np.load(out / "paths.npz")
    table_lo, table_hi = np.array([1.4, 1.1]), np.array([2.6, 1.9])  # conftest.table((2, 1.5)): 1.2 x 0.8 m
    for i, p in enumerate(listed):
        assert p["requested_goal"] == [2.0, 1.5] and "requested_start" not in p
        xy = data[f"path_{i}"][:, :2]
        assert p["goal_moved_m"] == pytest.approx(np.linalg.norm(xy[-1] - [2.0, 1.5]), abs=1e-3)
        assert 0.4 <= p["goal_moved_m"] <= 1.3  # out of the table and its 0.2 m body radius, within the snap
        on_table = np.all((xy > table_lo - 0.1) & (xy < table_hi + 0.1), axis=1)
        assert not on_table.any(), xy[on_table]
        assert p["min_clearance_m"] >= 0.2 - 0.05


def test_cached_decoder_context_gives_the_same_feasibility() -> None:
    torch.manual_seed(0)
    mapper = NeuralMapper(n_bps=64, hidden=64)
    ctx = mapper.encode_context(torch.rand(50, 64)).detach()
    z = mapper.sample_latents(1, 3)[0]
    np.testing.assert_allclose(mapper.feasibility_from(mapper.decoder_context(ctx), z), mapper.feasibility(ctx, z),
                               atol=1e-5)
    m = mapper.feasibility(ctx, z)
    assert m.min() >= 0 and np.allclose(m.max(1), 1.0)


class _BoxSDF:
    """Exact signed distance (m) to an axis-aligned box with centre `c` (3,) and half-extents `e` (3,)."""

    def __init__(self, c, e) -> None:
        self.c, self.e = np.asarray(c, float), np.asarray(e, float)

    def query(self, points: np.ndarray) -> np.ndarray:
        q = np.abs(points - self.c) - self.e
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def test_symmetry_augmentation_equals_the_bps_of_the_transformed_room() -> None:
    """Training copies under the square's symmetries are exact: the recomputed BPS feature equals the BPS of
    the room actually rotated / mirrored about the crop centre, built independently (a box moved and
    re-shaped by hand), and the direction follows the room."""
    from types import SimpleNamespace

    from scenemotion.geometry.bps import basis_points, bps_encode
    from scenemotion.planning.train import square_symmetries, transformed_bps

    centre = np.array([2.0, 3.0, 1.0])
    box_c, box_e = np.array([2.5, 3.2, 0.5]), np.array([0.3, 0.1, 0.5])  # a table-like box beside the crop centre
    basis = basis_points(256, 0)
    bps = BPSFeatures(basis=basis, radius_m=1.0, cells=np.zeros((1, 2), np.int32),
                      centers=centre[None].astype(np.float32), features=np.zeros((1, 256), np.float32))
    scene = SimpleNamespace(sdf=_BoxSDF(box_c, box_e), bps=bps)
    syms = square_symmetries()
    assert len(syms) == 8 and len({a.round().tobytes() for a in syms}) == 8
    for a in syms:
        assert np.allclose(a @ a.T, np.eye(2)) and (np.abs(a) == np.abs(a).round()).all()
        # the room mapped by A about the centre: the box centre moves, a 90° turn swaps its x / y extents
        moved_c = box_c.copy()
        moved_c[:2] = centre[:2] + a @ (box_c[:2] - centre[:2])
        moved_e = box_e.copy()
        moved_e[:2] = np.abs(a) @ box_e[:2]
        truth = bps_encode(_BoxSDF(moved_c, moved_e), centre[None], basis, 1.0)
        np.testing.assert_allclose(transformed_bps(scene, np.array([0]), a), truth, atol=1e-5)
    assert not np.allclose(transformed_bps(scene, np.array([0]), syms[1]),
                           transformed_bps(scene, np.array([0]), syms[0]))  # the copies do differ


def test_trained_mapper_predicts_directions_from_context_better_than_chance() -> None:
    """Contexts of two kinds, walked along x in the first and along y in the second (both ways): after a short
    training the prior's direction distribution beats a uniform guess on fresh contexts (NLL < ln 8) and the
    line of motion comes out right (axis error far below the 45° of chance)."""
    from scenemotion.planning.train import evaluate_mapper

    rng = np.random.default_rng(0)

    def data(n: int):
        kind = rng.integers(0, 2, n)
        feats = rng.random((n, 32)).astype(np.float32) * 0.3
        feats[:, 0] += kind  # the context tells the kind
        sense = rng.choice([-1.0, 1.0], n)
        dirs = np.where(kind[:, None] == 0, [[1.0, 0.0]], [[0.0, 1.0]]) * sense[:, None]
        return feats, dirs.astype(np.float32)

    torch.manual_seed(0)
    mapper = NeuralMapper(n_bps=32, hidden=64, latent=8)
    untrained = evaluate_mapper(mapper, *data(200))
    fit_mapper(*data(512), MapperTrainConfig(steps=300, batch=128, lr=3e-3), model=mapper)
    e = evaluate_mapper(mapper, *data(200))
    assert e["direction_nll"] < np.log(8) - 0.3 < untrained["direction_nll"] + 0.3
    assert e["axis_error_deg"] < 15.0 < untrained["axis_error_deg"]
