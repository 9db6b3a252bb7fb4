"""Stage 2 path planning benchmark: A* speed against peers, and the paper's Table 2 (path diversity)
with a naturalness proxy, on the corpus test rooms (or the sample rooms without a corpus).

    python benchmarks/planning.py [--corpus CORPUS_DIR] [--cache DIR] [--samples 50] [--pairs 4]
        [--parts speed,table2] [--rounds 5] [--threads 1] [--checkpoint DIR] [--compare-checkpoint DIR] [--quick]

Speed: ms per query on the same grids and start/goal pairs for our numba A* (standard cost, and
the Neural Mapper cost with m precomputed; the per-path m evaluation is timed apart), our previous
numba kernel (kept below as a peer), networkx `astar_path` on the same 8-connected graph (built
once, not timed), and a plain-Python heapq A*; every peer is checked to return the same least cost.
Times are the median over `--rounds` rounds of the mean over the queries (the machine is shared).
Table 2 is the library's measurement (`scenemotion.evaluation.paths_table`, the Table 2 part of
`scenemotion evaluate`: STD at 1/6 … 5/6 of arc length against standard A*, turning per metre, clearance,
length over standard A*, distance to the corpus' human walk between the same ends), with rows for λ = 1
and for other Neural Mapper checkpoints (`--compare-checkpoint`) added. With a corpus, a last table
scores each Neural Mapper checkpoint on the test clips' walking directions (see
`scenemotion.planning.train.evaluate_mapper`).
"""
from __future__ import annotations

import argparse
import heapq
import math
import sys
import time
from pathlib import Path

import numba
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.config import DEFAULT_PLAN, DEFAULT_PREPROCESS  # noqa: E402
from scenemotion.datasets.corpus.paths import grid_graph  # noqa: E402
from scenemotion.evaluation import (  # noqa: E402
    EvalSettings,
    RoomSpec,
    corpus_rooms,
    load_eval_models,
    paths_table,  # noqa: E402
)
from scenemotion.evaluation.paths_table import PathMethod, default_methods, path_table_room, query_pairs  # noqa: E402
from scenemotion.evaluation.report import table2_markdown  # noqa: E402
from scenemotion.evaluation.rooms import load_room  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.planning import GridSearch, Planner  # noqa: E402
from scenemotion.planning.astar import DIRECTIONS  # noqa: E402

FRACTIONS = np.arange(1, 6) / 6
SQ2 = math.sqrt(2.0)


# --- our previous kernel (as shipped before the rewrite), kept as a peer: float keys compared with a 1e-9 tie
# tolerance, a binary heap of (f, h, node) with stale entries, bounds / walkability / corner tests per neighbour,
# buffers cleared per query
@numba.njit(cache=True, inline="always")
def _prev_less(ka: float, ha: float, kb: float, hb: float) -> bool:
    # f within 1e-9 counts as a tie (sums of √2 in different orders differ in the last bits); then smaller h wins
    return ka < kb - 1e-9 or (ka <= kb + 1e-9 and ha < hb)


@numba.njit(cache=True)
def _prev_push(key, hkey, node, size, k, h, n):
    i = size
    key[i], hkey[i], node[i] = k, h, n
    while i > 0:
        parent = (i - 1) >> 1
        if _prev_less(key[i], hkey[i], key[parent], hkey[parent]):
            key[i], key[parent] = key[parent], key[i]
            hkey[i], hkey[parent] = hkey[parent], hkey[i]
            node[i], node[parent] = node[parent], node[i]
            i = parent
        else:
            break
    return size + 1


@numba.njit(cache=True)
def _prev_pop(key, hkey, node, size):
    top = node[0]
    size -= 1
    key[0], hkey[0], node[0] = key[size], hkey[size], node[size]
    i = 0
    while True:
        left, right, best = 2 * i + 1, 2 * i + 2, i
        if left < size and _prev_less(key[left], hkey[left], key[best], hkey[best]):
            best = left
        if right < size and _prev_less(key[right], hkey[right], key[best], hkey[best]):
            best = right
        if best == i:
            break
        key[i], key[best] = key[best], key[i]
        hkey[i], hkey[best] = hkey[best], hkey[i]
        node[i], node[best] = node[best], node[i]
        i = best
    return top, size


@numba.njit(cache=True)
def _prev_kernel(walkable, m, lam, use_m, corner_cutting, si, sj, gi, gj, g, parent, closed, key, hkey, node, dirs):
    nx, ny = walkable.shape
    g[:] = np.inf
    closed[:] = 0
    parent[:] = -1
    s, t = si * ny + sj, gi * ny + gj
    g[s] = 0.0
    dx, dy = abs(si - gi), abs(sj - gj)
    h0 = max(dx, dy) + (SQ2 - 1.0) * min(dx, dy)
    size = _prev_push(key, hkey, node, 0, h0, h0, s)
    expansions = 0
    while size > 0:
        cur, size = _prev_pop(key, hkey, node, size)
        if closed[cur]:
            continue
        closed[cur] = 1
        expansions += 1
        if cur == t:
            return g[t], expansions
        ci, cj = cur // ny, cur % ny
        gc = g[cur]
        for k in range(8):
            di, dj = dirs[k, 0], dirs[k, 1]
            qi, qj = ci + di, cj + dj
            if qi < 0 or qj < 0 or qi >= nx or qj >= ny or not walkable[qi, qj]:
                continue
            diag = di != 0 and dj != 0
            if diag and not corner_cutting and not (walkable[ci + di, cj] and walkable[ci, cj + dj]):
                continue
            q = qi * ny + qj
            if closed[q]:
                continue
            step = SQ2 if diag else 1.0
            if use_m:
                step += lam * (1.0 - m[ci, cj, k])
            gq = gc + step
            if gq < g[q]:
                g[q] = gq
                parent[q] = cur
                ex, ey = abs(qi - gi), abs(qj - gj)
                h = max(ex, ey) + (SQ2 - 1.0) * min(ex, ey)
                size = _prev_push(key, hkey, node, size, gq + h, h, q)
    return np.inf, expansions


class PreviousSearch:
    """Our A* before the fixed-point / 4-ary-heap rewrite (same rules, same least cost)."""

    def __init__(self, walkable: np.ndarray) -> None:
        self.walkable = np.ascontiguousarray(walkable, dtype=np.bool_)
        n = self.walkable.size
        self.g, self.parent, self.closed = np.empty(n), np.empty(n, np.int64), np.empty(n, np.uint8)
        self.key, self.hkey, self.node = np.empty(8 * n + 1), np.empty(8 * n + 1), np.empty(8 * n + 1, np.int64)
        self._no_m = np.zeros((1, 1, 8), np.float32)

    def search(self, s: tuple[int, int], t: tuple[int, int], m: np.ndarray | None = None, lam: float = 0.0) -> float:
        use_m = m is not None and lam != 0.0
        mm = np.ascontiguousarray(m, dtype=np.float32) if use_m else self._no_m
        return float(_prev_kernel(self.walkable, mm, float(lam), use_m, False, int(s[0]), int(s[1]), int(t[0]),
                                  int(t[1]), self.g, self.parent, self.closed, self.key, self.hkey, self.node,
                                  DIRECTIONS)[0])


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


def _ms(fn, reps: int) -> float:
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e3


def _per_query_ms(fn, pairs: list, rounds: int) -> float:
    """Median over `rounds` of the mean ms per query over `pairs` (rounds resist a busy machine's bursts)."""
    return float(np.median([_ms(lambda: [fn(p) for p in pairs], 1) / len(pairs) for _ in range(rounds)]))


def speed_table(grids: dict[str, tuple[np.ndarray, object]], queries: int, peer_queries: int,
                rounds: int = 5) -> list[str]:
    lam = DEFAULT_PLAN.lam
    rows = ["| grid | cells | ours standard (ms) | ours with λ(1−m) (ms) | expansions with λ(1−m) "
            "| m per path (ms) | previous numba, with λ(1−m) (ms) | networkx astar_path (ms) | Python heapq A* (ms) "
            "| previous / ours | networkx / ours | Python / ours |", "|---" * 12 + "|"]
    for name, (walkable, planner) in grids.items():
        gs, prev = GridSearch(walkable), PreviousSearch(walkable)
        pairs = query_pairs(walkable, queries, 0)
        if planner is not None:
            z = planner.mapper.sample_latents(1, 0)[0]
            planner.neural_m(z)  # the per-scene part: BPS context encoding, decoder's context share
            m_ms = _per_query_ms(lambda _: planner.neural_m(z), [0] * 5, rounds)
            m = planner.neural_m(z)
        else:
            m_ms = float("nan")
            m = np.random.default_rng(0).random(walkable.shape + (8,), dtype=np.float32)
        gs.search(*pairs[0]), gs.search(*pairs[0], m, lam), prev.search(*pairs[0], m, lam)  # compile / warm
        expansions = []
        for p in pairs:  # the same least cost as our previous kernel, with and without m
            for mm, lm in ((None, 0.0), (m, lam)):
                ours = gs.search(*p, mm, lm)[1]
                assert abs(prev.search(*p, mm, lm) - ours) <= 1e-6 * max(1.0, ours)
            expansions.append(gs.last_expansions)
        std = _per_query_ms(lambda p: gs.search(*p), pairs, rounds)
        neu = _per_query_ms(lambda p: gs.search(*p, m, lam), pairs, rounds)
        prev_neu = _per_query_ms(lambda p: prev.search(*p, m, lam), pairs, rounds)
        graph = nx_graph(walkable)
        ny = walkable.shape[1]
        sub = pairs[:peer_queries]
        for p in sub:  # same answer, or the comparison means nothing
            ours = gs.search(*p)[1]
            assert abs(nx_astar(graph, ny, *p) - ours) < 1e-6 and abs(python_astar(walkable, *p) - ours) < 1e-6
        nxt = np.mean([_ms(lambda p=p: nx_astar(graph, ny, *p), 1) for p in sub])
        pyt = np.mean([_ms(lambda p=p: python_astar(walkable, *p), 1) for p in sub])
        ours_sub = _per_query_ms(lambda p: gs.search(*p), sub, rounds)
        m_txt = "–" if not np.isfinite(m_ms) else f"{m_ms:.2f}"
        rows.append(f"| {name} | {walkable.shape[0]}×{walkable.shape[1]} | {std:.3f} | {neu:.3f} | "
                    f"{np.mean(expansions):.0f} | {m_txt} | {prev_neu:.3f} | {nxt:.1f} | {pyt:.1f} | "
                    f"{prev_neu / neu:.1f}× | {nxt / ours_sub:.0f}× | {pyt / ours_sub:.0f}× |")
    return rows


# --- Table 2 (the library's measurement, with extra rows) ------------------------------------------
def table2_rows(specs: list[RoomSpec], settings: EvalSettings, methods: list[PathMethod],
                cache: str | None) -> list[str]:
    """Table 2 over `specs` through `scenemotion.evaluation.paths_table`, with `methods` as its rows."""
    models = load_eval_models(settings)
    parts = [path_table_room(load_room(spec, models, settings.pipeline, cache), settings, methods) for spec in specs]
    return table2_markdown(paths_table.pool(parts), settings.to_dict())


def mapper_table(corpus_dir: Path, cache: str | None, checkpoints: list[tuple[str, str]]) -> list[str]:
    """How well each Neural Mapper checkpoint predicts the walking direction of the corpus's test clips."""
    from scenemotion.planning.mapper import load_mapper
    from scenemotion.planning.train import MapperTrainConfig, evaluate_mapper, load_clips

    test = load_clips(corpus_dir, "test", MapperTrainConfig(), cache)
    rows = ["| checkpoint | rooms | clips | direction NLL (nats; uniform 2.079) | axis error (°; chance 45) "
            "| direction error (°; chance 90) |", "|---|---|---|---|---|---|"]
    for label, ck in checkpoints:
        model, _ = load_mapper(ck)
        for r, room in [(None, "all")] + list(enumerate(test.rooms)):
            sel = np.ones(len(test.bps), bool) if r is None else test.room_of == r
            e = evaluate_mapper(model, test.bps[sel], test.dirs[sel])
            rows.append(f"| {label} | {room} | {int(sel.sum())} | {e['direction_nll']:.3f} | "
                        f"{e['axis_error_deg']:.1f} | {e['direction_error_deg']:.1f} |")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=None, help="corpus folder: Table 2 on its test rooms")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=4, help="start/goal pairs per room")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--peer-queries", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=5, help="timing rounds; the median is reported")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--parts", default="speed,table2", help="comma list of: speed, table2")
    ap.add_argument("--checkpoint", default=DEFAULT_PLAN.checkpoint_dir, help="Neural Mapper checkpoint folder")
    ap.add_argument("--compare-checkpoint", action="append", default=[],
                    help="another Neural Mapper checkpoint folder (repeatable): its rows are added to Table 2")
    ap.add_argument("--quick", action="store_true", help="smoke run: few queries and the --quick Table 2 counts")
    args = ap.parse_args()
    if args.quick:
        args.queries, args.peer_queries, args.rounds = 4, 2, 1
    torch.set_num_threads(args.threads)
    parts = set(args.parts.split(","))
    repo = Path(__file__).resolve().parents[1]
    sample_rooms = [repo / "data" / "scenes" / f"{n}.ply" for n in ("living_0", "bedroom_0", "apartment_0")]
    pre_rooms = {p.stem: preprocess_scene(p, DEFAULT_PREPROCESS, cache_root=args.cache) for p in sample_rooms}
    plan_cfg = DEFAULT_PLAN.replace(checkpoint_dir=args.checkpoint)

    if "speed" in parts:
        grids = {"synthetic 10 × 10 m (random m)": (synthetic_grid(), None)}
        grids.update({n: (pre.floor.walkable, Planner(pre, plan_cfg)) for n, pre in pre_rooms.items()})
        print(f"## A* speed ({args.queries} queries per grid; networkx and Python on the first {args.peer_queries}; "
              f"median of {args.rounds} rounds; {args.threads} torch thread(s))\n")
        print("\n".join(speed_table(grids, args.queries, args.peer_queries, args.rounds)))
    if "table2" not in parts:
        return 0

    if args.corpus is not None:
        specs = corpus_rooms(args.corpus)
        where = f"corpus test rooms {', '.join(r.room_id for r in specs)}"
    else:
        specs = [RoomSpec(p.stem, str(p), split="folder") for p in sample_rooms]
        where = "sample rooms"
    base = EvalSettings.quick() if args.quick else EvalSettings(path_pairs=args.pairs, paths_per_pair=args.samples)
    pipeline = base.pipeline
    settings = base.replace(tables=("paths",), pipeline=pipeline.replace(
        plan=pipeline.plan.replace(checkpoint_dir=args.checkpoint)))
    lam = settings.pipeline.plan.lam
    methods = default_methods(settings) + [PathMethod("Random noise (λ = 1)", "random", 1.0),
                                           PathMethod("Neural Mapper (λ = 1)", "neural", 1.0)]
    checkpoints = [(args.checkpoint, args.checkpoint)]
    for other in args.compare_checkpoint:
        methods += [PathMethod(f"Neural Mapper, {other} (λ = {lam:g})", "neural", None, other),
                    PathMethod(f"Neural Mapper, {other} (λ = 1)", "neural", 1.0, other)]
        checkpoints.append((other, other))
    print(f"\n## Table 2 ({where}; Neural Mapper from {args.checkpoint})\n")
    print("\n".join(table2_rows(specs, settings, methods, args.cache)))
    if args.corpus is not None:
        print("\n## Neural Mapper on the corpus test clips (prior latents)\n")
        print("\n".join(mapper_table(args.corpus, args.cache, checkpoints)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
