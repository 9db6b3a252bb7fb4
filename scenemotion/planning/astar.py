"""Compiled A* on the 8-connected walkability grid (paper §3.3), the search core of Stage 2.

Edge cost from cell p to neighbour q in direction k: its length in cells (1 or √2) plus
λ·(1 − m[p, k]), with m ∈ [0, 1] the per-edge feasibility (Neural Mapper, noise baselines, or none
for standard A*). The extra term is never negative, so the octile heuristic stays admissible and
consistent and the search returns a least-cost path for the full cost. Buffers live in `GridSearch`
and are reused across queries on the same grid.
"""

from __future__ import annotations

import numba
import numpy as np

#: the 8 directions (di, dj) in grid indices (i along world x, j along world y); index k of m[..., k]
DIRECTIONS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], dtype=np.int64)
#: unit vectors (8, 2) of those directions in the world x-y plane
DIRECTION_UNITS = DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)
_SQRT2 = float(np.sqrt(2.0))


@numba.njit(cache=True, inline="always")
def _less(ka: float, ha: float, kb: float, hb: float) -> bool:
    # f within 1e-9 counts as a tie (sums of √2 in different orders differ in the last bits); then smaller h wins
    return ka < kb - 1e-9 or (ka <= kb + 1e-9 and ha < hb)


@numba.njit(cache=True)
def _push(key, hkey, node, size, k, h, n):
    i = size
    key[i], hkey[i], node[i] = k, h, n
    while i > 0:
        parent = (i - 1) >> 1
        if _less(key[i], hkey[i], key[parent], hkey[parent]):
            key[i], key[parent] = key[parent], key[i]
            hkey[i], hkey[parent] = hkey[parent], hkey[i]
            node[i], node[parent] = node[parent], node[i]
            i = parent
        else:
            break
    return size + 1


@numba.njit(cache=True)
def _pop(key, hkey, node, size):
    top = node[0]
    size -= 1
    key[0], hkey[0], node[0] = key[size], hkey[size], node[size]
    i = 0
    while True:
        left, right, best = 2 * i + 1, 2 * i + 2, i
        if left < size and _less(key[left], hkey[left], key[best], hkey[best]):
            best = left
        if right < size and _less(key[right], hkey[right], key[best], hkey[best]):
            best = right
        if best == i:
            break
        key[i], key[best] = key[best], key[i]
        hkey[i], hkey[best] = hkey[best], hkey[i]
        node[i], node[best] = node[best], node[i]
        i = best
    return top, size


@numba.njit(cache=True)
def astar_kernel(walkable, m, lam, use_m, corner_cutting, si, sj, gi, gj, g, parent, closed, key, hkey, node, dirs):
    """A* from (si, sj) to (gi, gj); fills g / parent; returns (cost, expansions), cost = inf if unreachable."""
    nx, ny = walkable.shape
    g[:] = np.inf
    closed[:] = 0
    parent[:] = -1
    s, t = si * ny + sj, gi * ny + gj
    g[s] = 0.0
    dx, dy = abs(si - gi), abs(sj - gj)
    h0 = max(dx, dy) + (_SQRT2 - 1.0) * min(dx, dy)
    size = _push(key, hkey, node, 0, h0, h0, s)
    expansions = 0
    while size > 0:
        cur, size = _pop(key, hkey, node, size)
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
            step = _SQRT2 if diag else 1.0
            if use_m:
                step += lam * (1.0 - m[ci, cj, k])
            gq = gc + step
            if gq < g[q]:
                g[q] = gq
                parent[q] = cur
                ex, ey = abs(qi - gi), abs(qj - gj)
                h = max(ex, ey) + (_SQRT2 - 1.0) * min(ex, ey)
                size = _push(key, hkey, node, size, gq + h, h, q)
    return np.inf, expansions


@numba.njit(cache=True)
def _trace(parent, s, t, ny):
    n = 1
    c = t
    while c != s:
        c = parent[c]
        n += 1
    out = np.empty((n, 2), dtype=np.int64)
    c = t
    for i in range(n - 1, -1, -1):
        out[i, 0], out[i, 1] = c // ny, c % ny
        if i > 0:
            c = parent[c]
    return out


class GridSearch:
    """A* on one walkability mask (nx, ny) with reusable buffers; `search` is one query."""

    def __init__(self, walkable: np.ndarray, corner_cutting: bool = False) -> None:
        self.walkable = np.ascontiguousarray(walkable, dtype=np.bool_)
        self.corner_cutting = bool(corner_cutting)
        n = self.walkable.size
        self.g = np.empty(n, np.float64)
        self.parent = np.empty(n, np.int64)
        self.closed = np.empty(n, np.uint8)
        self.key = np.empty(8 * n + 1, np.float64)
        self.hkey = np.empty(8 * n + 1, np.float64)
        self.node = np.empty(8 * n + 1, np.int64)
        self._no_m = np.zeros((1, 1, 8), np.float32)
        self.last_expansions = 0

    def search(self, start: tuple[int, int], goal: tuple[int, int], m: np.ndarray | None = None,
               lam: float = 0.0) -> tuple[np.ndarray | None, float]:
        """Cells (C, 2) of a least-cost path start → goal (None when unreachable) and its cost in cell units.

        `m` (nx, ny, 8) float32 in [0, 1]: feasibility of leaving cell p in direction k (None: standard A*).
        """
        ny = self.walkable.shape[1]
        use_m = m is not None and lam != 0.0
        mm = np.ascontiguousarray(m, dtype=np.float32) if use_m else self._no_m
        if use_m and mm.shape != self.walkable.shape + (8,):
            raise ValueError(f"m has shape {mm.shape}; expected {self.walkable.shape + (8,)}")
        si, sj = int(start[0]), int(start[1])
        gi, gj = int(goal[0]), int(goal[1])
        cost, self.last_expansions = astar_kernel(self.walkable, mm, float(lam), use_m, self.corner_cutting,
                                                  si, sj, gi, gj, self.g, self.parent, self.closed,
                                                  self.key, self.hkey, self.node, DIRECTIONS)
        if not np.isfinite(cost):
            return None, float("inf")
        return _trace(self.parent, si * ny + sj, gi * ny + gj, ny), float(cost)
