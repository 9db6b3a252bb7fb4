"""Compiled A* on the 8-connected walkability grid (paper §3.3), the search core of Stage 2.

Edge cost from cell p to neighbour q in direction k: its length in cells (1 or √2) plus
λ·(1 − m[p, k]), with m ∈ [0, 1] the per-edge feasibility (Neural Mapper, noise baselines, or none
for standard A*). The extra term is never negative, so the octile heuristic stays admissible and
consistent and the search returns a least-cost path for the full cost.

Speed (docs/performance.md, "Planning"): everything a query can reuse lives in `GridSearch` — the
grid padded by one blocked cell with a bit mask of legal moves per cell (walkability and the corner
rule folded in, so the inner loop has no bounds or corner tests), flat neighbour offsets, the g /
parent / heap buffers, and a generation stamp per cell instead of clearing them per query. Costs
are fixed-point integers (`GridSearch.scale` units per cell, chosen per query so no key can
overflow; 2^28 ≈ 2.7e8 on a 200 × 200 grid at λ = 3): sums are exact, so equal-cost paths tie exactly
and the least cost is exact for the rounded edge costs (each off by ≤ 0.5 / scale). The open set is a 4-ary
heap with decrease-key (one entry per cell) of int64 keys f << 16 | h, so equal f pops smaller h.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from scenemotion.errors import ConfigError

#: the 8 directions (di, dj) in grid indices (i along world x, j along world y); index k of m[..., k]
DIRECTIONS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], dtype=np.int64)
#: unit vectors (8, 2) of those directions in the world x-y plane
DIRECTION_UNITS = DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)
_SQRT2 = math.sqrt(2.0)
_EMPTY = np.int64(2**63 - 1)  # heap sentinel: every slot at or past the heap's size holds it
_KEY_BITS = 47  # f occupies the key's top 47 bits, the tie-breaking h its low 16
_H_BITS = 16


@numba.njit(cache=True)
def _move_masks(walkable: np.ndarray, corner_cutting: bool) -> np.ndarray:
    """Bit k of cell (i + 1, j + 1) of the padded grid, flattened: the step in direction k is legal."""
    nx, ny = walkable.shape
    width = ny + 2
    out = np.zeros((nx + 2) * width, np.uint8)
    for i in range(nx):
        for j in range(ny):
            bits = 0
            for k in range(8):
                di, dj = DIRECTIONS[k, 0], DIRECTIONS[k, 1]
                qi, qj = i + di, j + dj
                if qi < 0 or qj < 0 or qi >= nx or qj >= ny or not walkable[qi, qj]:
                    continue
                if di != 0 and dj != 0 and not corner_cutting and not (walkable[i + di, j] and walkable[i, j + dj]):
                    continue
                bits |= 1 << k
            out[(i + 1) * width + j + 1] = bits
    return out


@numba.njit(cache=True)
def astar_kernel(moves, row, col, ny, offsets, step_q, m, lam_q, use_m, s, t, h_unit, h_diag, h_shift,
                 g, parent, stamp, gen, pos, key, node):
    """A* from padded cell `s` to `t` with integer costs; fills g / parent; returns (g[t], expansions), g[t] = -1
    when unreachable. `stamp[c]` is 2·gen while c is open (g[c] valid) and 2·gen + 1 once closed; other
    values mean unseen this query. `key` must hold `_EMPTY` from index 0 on; it is left that way."""
    opened, closed = 2 * gen, 2 * gen + 1
    ti, tj = row[t], col[t]
    dx, dy = abs(row[s] - ti), abs(col[s] - tj)
    h = max(dx, dy) * h_unit + min(dx, dy) * h_diag
    g[s], parent[s], stamp[s], pos[s] = 0, -1, opened, 0
    key[0], node[0] = (h << _H_BITS) | (h >> h_shift), s
    size = 1
    expansions = 0
    while size > 0:
        cur = node[0]
        size -= 1
        last_key, last = key[size], node[size]
        key[size] = _EMPTY
        if size > 0:  # sift the last entry down from the root; empty slots read as _EMPTY
            i = 0
            while True:
                c = 4 * i + 1
                k0, k1, k2, k3 = key[c], key[c + 1], key[c + 2], key[c + 3]
                a, ka = c + np.int64(k1 < k0), min(k0, k1)
                b, kb = c + 2 + np.int64(k3 < k2), min(k2, k3)
                if kb < ka:
                    a, ka = b, kb
                if ka >= last_key:
                    break
                key[i] = ka
                moved = node[a]
                node[i], pos[moved] = moved, i
                i = a
            key[i], node[i], pos[last] = last_key, last, i
        stamp[cur] = closed
        expansions += 1
        if cur == t:
            for i in range(size):
                key[i] = _EMPTY
            return g[t], expansions
        gc = g[cur]
        bits = moves[cur]
        base = ((row[cur] - 1) * ny + col[cur] - 1) * 8
        for k in range(8):
            if not (bits >> k) & 1:
                continue
            q = cur + offsets[k]
            sq = stamp[q]
            if sq == closed:
                continue
            gq = gc + step_q[k]
            if use_m:
                gq += np.int64(lam_q * (1.0 - m[base + k]) + 0.5)
            if sq == opened:
                if gq >= g[q]:
                    continue
                i = pos[q]  # decrease-key: h is unchanged, so the key only shrinks
            else:
                i = size
                size += 1
            g[q], parent[q], stamp[q] = gq, cur, opened
            ex, ey = abs(row[q] - ti), abs(col[q] - tj)
            h = max(ex, ey) * h_unit + min(ex, ey) * h_diag
            kq = ((gq + h) << _H_BITS) | (h >> h_shift)
            while i > 0:
                p = (i - 1) >> 2
                if kq >= key[p]:
                    break
                key[i] = key[p]
                moved = node[p]
                node[i], pos[moved] = moved, i
                i = p
            key[i], node[i], pos[q] = kq, q, i
    return np.int64(-1), expansions


@numba.njit(cache=True)
def _trace(parent, s, t, width):
    n = 1
    c = t
    while c != s:
        c = parent[c]
        n += 1
    out = np.empty((n, 2), dtype=np.int64)
    c = t
    for i in range(n - 1, -1, -1):
        out[i, 0], out[i, 1] = c // width - 1, c % width - 1
        if i > 0:
            c = parent[c]
    return out


class GridSearch:
    """A* on one walkability mask (nx, ny) with reusable buffers; `search` is one query."""

    def __init__(self, walkable: np.ndarray, corner_cutting: bool = False) -> None:
        self.walkable = np.ascontiguousarray(walkable, dtype=np.bool_)
        if self.walkable.ndim != 2 or self.walkable.size == 0:
            raise ConfigError(f"walkable mask has shape {self.walkable.shape}; expected a non-empty (nx, ny) grid")
        self.corner_cutting = bool(corner_cutting)
        nx, ny = self.walkable.shape
        self.width = ny + 2
        self.moves = _move_masks(self.walkable, self.corner_cutting)
        n = self.moves.size
        cells = np.arange(n, dtype=np.int64)
        self.row, self.col = cells // self.width, cells % self.width
        self.offsets = DIRECTIONS[:, 0] * self.width + DIRECTIONS[:, 1]
        self.g = np.zeros(n, np.int64)
        self.parent = np.zeros(n, np.int64)
        self.pos = np.zeros(n, np.int64)
        self.stamp = np.zeros(n, np.int64)
        self.gen = 0
        self.key = np.full(4 * n + 8, _EMPTY, np.int64)  # one entry per cell; 4 children of the last read too
        self.node = np.zeros(4 * n + 8, np.int64)
        self._no_m = np.zeros(8, np.float32)
        self._walkable_cells = int(self.walkable.sum())
        self.scale = 1.0  #: fixed-point units per cell of the last query
        self.last_expansions = 0

    def _scale(self, lam: float) -> float:
        """Largest power of two such that any f of this grid fits in `_KEY_BITS` bits: a simple path crosses
        each walkable cell once at most, at √2 + λ per step, and h ≤ √2 · max(nx, ny)."""
        f_max = self._walkable_cells * (_SQRT2 + lam) + _SQRT2 * max(self.walkable.shape) + 2.0
        return float(2.0 ** (_KEY_BITS - 1 - math.ceil(math.log2(f_max))))

    def search(self, start: tuple[int, int], goal: tuple[int, int], m: np.ndarray | None = None,
               lam: float = 0.0) -> tuple[np.ndarray | None, float]:
        """Cells (C, 2) of a least-cost path start → goal (None when unreachable) and its cost in cell units.

        `m` (nx, ny, 8) float32 in [0, 1]: feasibility of leaving cell p in direction k (None: standard A*).
        """
        nx, ny = self.walkable.shape
        use_m = m is not None and lam != 0.0
        if use_m:
            mm = np.ascontiguousarray(m, dtype=np.float32)
            if mm.shape != (nx, ny, 8):
                raise ConfigError(f"feasibility m has shape {mm.shape}; expected {(nx, ny, 8)} (grid × 8 directions)")
            mm = mm.reshape(-1)
        else:
            mm = self._no_m
        if lam < 0 or not math.isfinite(lam):
            raise ConfigError(f"lam={lam!r}: the feasibility weight must be finite and >= 0")
        ends = []
        for name, cell in (("start", start), ("goal", goal)):
            i, j = int(cell[0]), int(cell[1])
            if not (0 <= i < nx and 0 <= j < ny):
                raise ConfigError(f"{name} cell {(i, j)} lies outside the {nx} × {ny} grid")
            ends.append((i + 1) * self.width + j + 1)
        s, t = ends
        self.gen += 1
        if 2 * self.gen + 1 >= 2**62:  # never in practice; keeps stamps unambiguous
            self.stamp[:], self.gen = 0, 1
        scale = self.scale = self._scale(lam if use_m else 0.0)
        unit, diag = round(scale), round(_SQRT2 * scale)
        step_q = np.where((DIRECTIONS != 0).all(1), diag, unit).astype(np.int64)
        h_max = max(nx, ny) * diag + 1
        h_shift = max(0, h_max.bit_length() - _H_BITS)
        cost, self.last_expansions = astar_kernel(
            self.moves, self.row, self.col, ny, self.offsets, step_q, mm, float(lam) * scale, use_m, s, t,
            unit, diag - unit, h_shift, self.g, self.parent, self.stamp, self.gen, self.pos, self.key, self.node)
        if cost < 0:
            return None, float("inf")
        return _trace(self.parent, s, t, self.width), float(cost) / scale
