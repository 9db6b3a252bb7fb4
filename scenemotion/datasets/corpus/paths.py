"""Human-like walking paths for the corpus: clearance-seeking, smooth, and varied by a seed.

Not the planner of the pipeline (that is A* with the learned Neural Mapper, `scenemotion.planning`):
these paths are what the Neural Mapper learns from, so they must not be shortest paths. Each path
minimises a cost that grows near obstacles and carries a smooth random field drawn from the seed,
then is smoothed as far as it stays on walkable cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from scenemotion.errors import ScenemotionError
from scenemotion.geometry.floor import FloorMaps
from scenemotion.planning.smoothing import smooth_on_walkable

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


class NoPathError(ScenemotionError):
    """No walkable route joins two points of a room."""


@dataclass(frozen=True)
class PathStyle:
    """How a corpus path is drawn: clearance preference, randomness, smoothing."""

    clearance_weight: float = 2.0  #: extra cost per metre at zero margin above the body radius
    clearance_scale_m: float = 0.25  #: how fast that extra cost decays with margin
    noise_weight: float = 0.6  #: amplitude of the smooth random cost field
    noise_scale_m: float = 0.6  #: correlation length of that field
    smooth_m: float = 0.25  #: Gaussian smoothing of the polyline (reduced where it would leave walkable cells)
    step_m: float = 0.05  #: spacing of the output polyline


def nearest_walkable(floor: FloorMaps, xy: np.ndarray, component: np.ndarray | None = None) -> np.ndarray:
    """Cell (2,) of the walkable cell (optionally inside `component`) nearest to world point `xy`."""
    mask = floor.walkable if component is None else component
    cells = np.argwhere(mask)
    if len(cells) == 0:
        raise NoPathError("the room has no walkable cell; check the scene and the body radius")
    centres = floor.center_of(cells)
    return cells[np.argmin(np.linalg.norm(centres - np.asarray(xy)[None], axis=1))]


def walkable_components(floor: FloorMaps) -> np.ndarray:
    """Label map (nx, ny) of 8-connected walkable regions (0 = not walkable)."""
    labels, _ = ndimage.label(floor.walkable, structure=np.ones((3, 3)))
    return labels


def cost_field(floor: FloorMaps, body_radius_m: float, style: PathStyle, rng: np.random.Generator) -> np.ndarray:
    """Per-cell traversal cost (nx, ny) >= 1 on walkable cells, inf elsewhere."""
    margin = np.clip(floor.clearance - body_radius_m, 0.0, None)
    near_obstacle = style.clearance_weight * np.exp(-margin / style.clearance_scale_m)
    sigma = style.noise_scale_m / floor.cell_m
    noise = ndimage.gaussian_filter(rng.standard_normal(floor.walkable.shape), sigma, mode="reflect")
    noise = (noise - noise.min()) / max(noise.max() - noise.min(), 1e-9)
    cost = 1.0 + near_obstacle + style.noise_weight * noise
    return np.where(floor.walkable, cost, np.inf)


def grid_graph(cost: np.ndarray, cell_m: float) -> sparse.csr_matrix:
    """8-connected graph over finite-cost cells; an edge costs its length times the mean of its cells' costs."""
    nx, ny = cost.shape
    index = np.arange(nx * ny).reshape(nx, ny)
    flat = cost.reshape(-1)
    rows, cols, weights = [], [], []
    for di, dj in _NEIGHBOURS:
        src = index[max(0, -di):nx - max(0, di), max(0, -dj):ny - max(0, dj)].reshape(-1)
        dst = index[max(0, di):nx - max(0, -di), max(0, dj):ny - max(0, -dj)].reshape(-1)
        ok = np.isfinite(flat[src]) & np.isfinite(flat[dst])
        rows.append(src[ok])
        cols.append(dst[ok])
        weights.append(np.hypot(di, dj) * cell_m * 0.5 * (flat[src[ok]] + flat[dst[ok]]))
    return sparse.csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(nx * ny, nx * ny))


def corpus_path(floor: FloorMaps, start_xy: np.ndarray, goal_xy: np.ndarray, body_radius_m: float,
                rng: np.random.Generator, style: PathStyle = PathStyle(),
                components: np.ndarray | None = None) -> np.ndarray:
    """A smooth, clearance-seeking, seed-varied walking path (P, 2) in metres from start to goal.

    Both ends snap to the nearest walkable cell; the polyline is resampled every `style.step_m`.
    `components` (from `walkable_components`) saves recomputing them for every path of a room.
    """
    components = walkable_components(floor) if components is None else components
    start = nearest_walkable(floor, start_xy)
    comp = components[tuple(start)]
    goal = nearest_walkable(floor, goal_xy, components == comp)
    cost = cost_field(floor, body_radius_m, style, rng)
    graph = grid_graph(cost, floor.cell_m)
    ny = floor.walkable.shape[1]
    s, g = start[0] * ny + start[1], goal[0] * ny + goal[1]
    dist, pred = csgraph.dijkstra(graph, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        raise NoPathError(f"no walkable route from {np.round(start_xy, 2).tolist()} to {np.round(goal_xy, 2).tolist()}")
    chain = [g]
    while chain[-1] != s:
        chain.append(pred[chain[-1]])
    cells = np.array([(c // ny, c % ny) for c in chain[::-1]])
    return smooth_on_walkable(floor, floor.center_of(cells), style.smooth_m, style.step_m)
