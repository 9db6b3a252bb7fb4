"""Stage 2 path planning benchmark: A* speed against peers, and the paper's Table 2 (path diversity)
with a naturalness proxy, on the corpus test rooms (or the sample rooms without a corpus).

    python benchmarks/planning.py [--corpus CORPUS_DIR] [--cache DIR] [--samples 50] [--pairs 4]

Speed: ms per query on the same grids and start/goal pairs for our numba A* (standard cost, and
the Neural Mapper cost with m precomputed; the per-path m evaluation is timed apart), networkx
`astar_path` on the same 8-connected graph (built once, not timed), and a plain-Python heapq A*.
Diversity: per start/goal pair, `--samples` paths per method; at 1/6 … 5/6 of arc length the
distance to the standard-A* path at the same fraction; the standard deviation over samples, averaged
over pairs. Naturalness: turning angle per metre (paths resampled every 0.25 m, so gait sway and
grid steps below that scale do not count), mean clearance (distance to the nearest obstacle
column), length over the standard-A* length, and the mean distance to the human-like corpus path
between the same ends. The corpus' human-like paths give the reference row.
"""

from __future__ import annotations

import argparse
import heapq
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.config import DEFAULT_PLAN, DEFAULT_PREPROCESS  # noqa: E402
from scenemotion.datasets.corpus.paths import grid_graph, resample  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.planning import GridSearch, Planner  # noqa: E402
from scenemotion.planning.astar import DIRECTIONS  # noqa: E402

FRACTIONS = np.arange(1, 6) / 6
SQ2 = math.sqrt(2.0)


# --- peers ------------------------------------------------------------------------------------------
def python_astar(walkable: np.ndarray, s: tuple[int, int], t: tuple[int, int]) -> float:
    """Plain-Python heapq A*, same rules as ours (8-connected, no corner cutting, octile h)."""
    nx, ny = walkable.shape
    w = walkable.tolist()

    def h(i: int, j: int) -> float:
        dx, dy = abs(i - t[0]), abs(j - t[1])
        return max(dx, dy) + (SQ2 - 1) * min(dx, dy)

    g = {s: 0.0}
    heap = [(h(*s), s)]
    closed = set()
    while heap:
        _, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == t:
            return g[cur]
        closed.add(cur)
        ci, cj = cur
        for di, dj in DIRECTIONS.tolist():
            qi, qj = ci + di, cj + dj
            if not (0 <= qi < nx and 0 <= qj < ny) or not w[qi][qj]:
                continue
            if di and dj and not (w[ci + di][cj] and w[ci][cj + dj]):
                continue
            gq = g[cur] + (SQ2 if di and dj else 1.0)
            if gq < g.get((qi, qj), math.inf):
                g[(qi, qj)] = gq
                heapq.heappush(heap, (gq + h(qi, qj), (qi, qj)))
    return math.inf


def nx_graph(walkable: np.ndarray):
    import networkx as nx

    graph = grid_graph(np.where(walkable, 1.0, np.inf), 1.0).tocoo()
    ny = walkable.shape[1]
    pi, pj, qi, qj = graph.row // ny, graph.row % ny, graph.col // ny, graph.col % ny
    keep = ((pi == qi) | (pj == qj)) | (walkable[qi, pj] & walkable[pi, qj])
    g = nx.DiGraph()
    g.add_weighted_edges_from(zip(graph.row[keep].tolist(), graph.col[keep].tolist(), graph.data[keep].tolist()))
    return g


def nx_astar(graph, ny: int, s: tuple[int, int], t: tuple[int, int]) -> float:
    import networkx as nx

    def h(a: int, b: int) -> float:
        dx, dy = abs(a // ny - b // ny), abs(a % ny - b % ny)
        return max(dx, dy) + (SQ2 - 1) * min(dx, dy)

    path = nx.astar_path(graph, s[0] * ny + s[1], t[0] * ny + t[1], heuristic=h, weight="weight")
    return float(sum(graph[a][b]["weight"] for a, b in zip(path[:-1], path[1:])))


def synthetic_grid(n: int = 200, seed: int = 0) -> np.ndarray:
    """A 10 × 10 m room (n × n cells) with 25 random box obstacles."""
    rng = np.random.default_rng(seed)
    w = np.zeros((n, n), bool)
    w[2:-2, 2:-2] = True
    for _ in range(25):
        i, j = rng.integers(5, n - 30, 2)
        w[i:i + rng.integers(6, 28), j:j + rng.integers(6, 28)] = False
    return w


def query_pairs(walkable: np.ndarray, n: int, seed: int, min_cells: int = 40) -> list[tuple[tuple, tuple]]:
    from scipy import ndimage

    labels, _ = ndimage.label(walkable, structure=np.ones((3, 3)))
    big = np.bincount(labels.ravel())[1:].argmax() + 1
    cells = np.argwhere(labels == big)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        a, b = cells[rng.integers(len(cells), size=2)]
        if np.abs(a - b).max() >= min_cells:
            out.append((tuple(int(v) for v in a), tuple(int(v) for v in b)))
    return out


def _ms(fn, reps: int) -> float:
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e3


def speed_table(grids: dict[str, tuple[np.ndarray, object]], queries: int, peer_queries: int) -> list[str]:
    rows = ["| grid | cells | ours standard (ms) | ours neural cost (ms) | m per path (ms) | networkx astar_path (ms) "
            "| Python heapq A* (ms) | networkx / ours | Python / ours |", "|---|---|---|---|---|---|---|---|---|"]
    for name, (walkable, planner) in grids.items():
        gs = GridSearch(walkable)
        pairs = query_pairs(walkable, queries, 0)
        if planner is not None:
            z = planner.mapper.sample_latents(1, 0)[0]
            planner.neural_m(z)  # the per-scene part: BPS context encoding, decoder's context share
            m_ms = _ms(lambda: planner.neural_m(z), 5)
            m = planner.neural_m(z)
        else:
            m_ms = float("nan")
            m = np.random.default_rng(0).random(walkable.shape + (8,), dtype=np.float32)
        gs.search(*pairs[0]), gs.search(*pairs[0], m, DEFAULT_PLAN.lam)  # compile / warm
        std = np.mean([_ms(lambda p=p: gs.search(*p), 3) for p in pairs])
        neu = np.mean([_ms(lambda p=p: gs.search(*p, m, DEFAULT_PLAN.lam), 3) for p in pairs])
        graph = nx_graph(walkable)
        ny = walkable.shape[1]
        sub = pairs[:peer_queries]
        for p in sub:  # same answer, or the comparison means nothing
            ours = gs.search(*p)[1]
            assert abs(nx_astar(graph, ny, *p) - ours) < 1e-6 and abs(python_astar(walkable, *p) - ours) < 1e-6
        nxt = np.mean([_ms(lambda p=p: nx_astar(graph, ny, *p), 1) for p in sub])
        pyt = np.mean([_ms(lambda p=p: python_astar(walkable, *p), 1) for p in sub])
        ours_sub = np.mean([_ms(lambda p=p: gs.search(*p), 3) for p in sub])
        rows.append(f"| {name} | {walkable.shape[0]}×{walkable.shape[1]} | {std:.3f} | {neu:.3f} | {m_ms:.2f} | "
                    f"{nxt:.1f} | {pyt:.1f} | {nxt / ours_sub:.0f}× | {pyt / ours_sub:.0f}× |")
    return rows


# --- Table 2 --------------------------------------------------------------------------------------
def at_fractions(xy: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = FRACTIONS * s[-1]
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], 1)


def naturalness(xy: np.ndarray, floor) -> tuple[float, float]:
    """(turning angle per metre (deg/m) at 0.25 m resampling, mean clearance (m))."""
    length = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
    r = resample(xy, 0.25)
    d = np.diff(r, axis=0)
    head = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(head) + np.pi) % (2 * np.pi) - np.pi).sum() if len(head) > 1 else 0.0
    ij = np.clip(floor.cell_of(xy), 0, np.array(floor.walkable.shape) - 1)
    return float(np.degrees(turn) / max(length, 1e-9)), float(floor.clearance[ij[:, 0], ij[:, 1]].mean())


def mean_dist_to(xy: np.ndarray, ref: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return float(cKDTree(resample(ref, 0.05)).query(resample(xy, 0.05))[0].mean())


def human_paths(corpus_dir: Path, room_id: str, min_len_m: float = 2.0) -> list[np.ndarray]:
    """Contiguous walk runs (P, 2) of a corpus room, pelvis xy, at least `min_len_m` long."""
    from scenemotion.datasets.corpus.store import load_corpus

    c = load_corpus(corpus_dir)
    out = []
    sel = (c.room_id == room_id) & (c.action == "walk")
    for sid in np.unique(c.sequence_id[sel]):
        idx = np.flatnonzero(sel & (c.sequence_id == sid))
        idx = idx[np.argsort(c.frame[idx])]
        for run in np.split(idx, np.flatnonzero(np.diff(c.frame[idx]) != 1) + 1):
            xy = c.transl[run, :2].astype(np.float64)
            if len(xy) > 1 and np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() >= min_len_m:
                out.append(xy)
    return out


def table2(rooms: list[tuple[str, object, list[np.ndarray]]], samples: int, pairs: int,
           methods: list[tuple[str, str, float]]) -> list[str]:
    stats: dict[str, dict[str, list]] = {}
    human: dict[str, list] = {"d": [], "turn": [], "clear": [], "ratio": []}
    for name, pre, humans in rooms:
        floor = pre.floor
        if humans:
            ends = [(h[0], h[-1], h) for h in humans[:pairs]]
        else:
            cells = query_pairs(floor.walkable, pairs, 1, min_cells=50)
            ends = [(floor.center_of(np.array(a)), floor.center_of(np.array(b)), None) for a, b in cells]
        planners = {lam: Planner(pre, DEFAULT_PLAN.replace(lam=lam)) for _, _, lam in methods}
        for a, b, h in ends:
            ref = planners[methods[0][2]].plan(a, b, 1, 0, "standard")[0]
            ref_f = at_fractions(ref.xy)
            if h is not None:
                t, c = naturalness(h, floor)
                human["d"].append(np.linalg.norm(at_fractions(h) - ref_f, axis=1))
                human["turn"].append(t), human["clear"].append(c)
                human["ratio"].append(np.linalg.norm(np.diff(h, axis=0), axis=1).sum() / ref.length_m)
            for label, method, lam in methods:
                st = stats.setdefault(label, {"std": [], "turn": [], "clear": [], "ratio": [], "human": [],
                                              "distinct": []})
                paths = planners[lam].plan(a, b, samples, 0, method)
                d = np.stack([np.linalg.norm(at_fractions(p.xy) - ref_f, axis=1) for p in paths])  # (S, 5)
                st["std"].append(d.std(0))
                nat = [naturalness(p.xy, floor) for p in paths]
                st["turn"].append(np.mean([n[0] for n in nat])), st["clear"].append(np.mean([n[1] for n in nat]))
                st["ratio"].append(np.mean([p.length_m / ref.length_m for p in paths]))
                st["distinct"].append(len({p.cells.tobytes() for p in paths}))
                if h is not None:
                    st["human"].append(np.mean([mean_dist_to(p.xy, h) for p in paths]))
    rows = ["| method | STD@1/6 | STD@1/3 | STD@1/2 | STD@2/3 | STD@5/6 | distinct / " + str(samples) +
            " | turning (°/m) | clearance (m) | length / standard | dist. to human path (m) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, st in stats.items():
        s = np.mean(st["std"], 0)
        hd = f"{np.mean(st['human']):.3f}" if st["human"] else "–"
        rows.append(f"| {label} | " + " | ".join(f"{v:.3f}" for v in s) +
                    f" | {np.mean(st['distinct']):.1f} | {np.mean(st['turn']):.1f} | {np.mean(st['clear']):.3f} | "
                    f"{np.mean(st['ratio']):.3f} | {hd} |")
    if human["d"]:
        d = np.mean(human["d"], 0)
        rows.append("| corpus human-like paths (mean distance, one per pair) | " + " | ".join(f"({v:.3f})" for v in d) +
                    f" | – | {np.mean(human['turn']):.1f} | {np.mean(human['clear']):.3f} | "
                    f"{np.mean(human['ratio']):.3f} | 0 |")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=None, help="corpus folder: Table 2 on its test rooms")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=4, help="start/goal pairs per room")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--peer-queries", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(2)
    repo = Path(__file__).resolve().parents[1]
    sample_rooms = [repo / "data" / "scenes" / f"{n}.ply" for n in ("living_0", "bedroom_0", "apartment_0")]

    pre_rooms = {p.stem: preprocess_scene(p, DEFAULT_PREPROCESS, cache_root=args.cache) for p in sample_rooms}
    grids = {"synthetic 10 × 10 m": (synthetic_grid(), None)}
    grids.update({n: (pre.floor.walkable, Planner(pre)) for n, pre in pre_rooms.items()})
    print(f"## A* speed ({args.queries} queries per grid; peers on the first {args.peer_queries})\n")
    print("\n".join(speed_table(grids, args.queries, args.peer_queries)))

    if args.corpus is not None:
        from scenemotion.datasets.corpus.store import read_manifest

        test = [r["room_id"] for r in read_manifest(args.corpus)["rooms"] if r["split"] == "test"]
        rooms = [(r, preprocess_scene(args.corpus / "rooms" / f"{r}.ply", DEFAULT_PREPROCESS, cache_root=args.cache),
                  human_paths(args.corpus, r)) for r in test]
        where = f"corpus test rooms {', '.join(test)}"
    else:
        rooms = [(n, pre, []) for n, pre in pre_rooms.items()]
        where = "sample rooms"
    lam = DEFAULT_PLAN.lam
    methods = [("standard A*", "standard", lam), (f"random noise (λ = {lam:g})", "random", lam),
               (f"shared noise (λ = {lam:g})", "shared", lam),
               (f"Neural Mapper (λ = {lam:g})", "neural", lam), ("random noise (λ = 1)", "random", 1.0),
               ("Neural Mapper (λ = 1)", "neural", 1.0)]
    print(f"\n## Table 2 ({where}; {args.pairs} pairs per room, {args.samples} samples per method; metres)\n")
    print("\n".join(table2(rooms, args.samples, args.pairs, methods)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
