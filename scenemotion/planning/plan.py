"""Stage 2 of the pipeline: diverse obstacle-free paths between two anchors (paper §3.3).

`plan(scene, start, goal, n_paths, seed, config, method)` runs A* on the scene's walkability grid
(minus avoid-regions) with cost g + h + λ(1 − m). m comes from the Neural Mapper evaluated on every
BPS cell once per path (one latent per path) and looked up per grid cell through the nearest BPS
cell, or from the noise baselines of the paper's Table 2. Paths come out as metric polylines.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import torch
from matplotlib.path import Path as MplPath
from scipy import ndimage

from scenemotion.config import DEFAULT_PLAN, PlanConfig
from scenemotion.errors import ConfigError, UnreachableError
from scenemotion.geometry.floor import FloorMaps
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.ids import derive_seed
from scenemotion.planning.approach import Approaches, walkable_components
from scenemotion.planning.astar import GridSearch
from scenemotion.planning.mapper import NeuralMapper, load_mapper
from scenemotion.planning.smoothing import resample, smooth_on_walkable
from scenemotion.threads import single_thread

log = logging.getLogger(__name__)

Method = Literal["neural", "standard", "random", "shared"]
METHODS: tuple[str, ...] = ("neural", "standard", "random", "shared")
#: an avoid-region: a box (xmin, ymin, xmax, ymax) or a polygon (K, 2) on the floor, in metres
Region = Sequence[float] | np.ndarray


@dataclass(frozen=True)
class PlannedPath:
    """One path: samples every `step_m` from the start anchor to the goal anchor.

    `yaw` follows the anchors' convention (rotation about +z of a body whose front is −Y), so the
    body front (sin yaw, −cos yaw) points along the walking direction. `connector` marks samples on
    the straight links from an off-grid anchor (a seat, a bed) to its walkable cell.
    """

    xy: np.ndarray  # (P, 2) metres
    z: np.ndarray  # (P,) floor height below each sample
    yaw: np.ndarray  # (P,) radians
    connector: np.ndarray  # (P,) bool
    cells: np.ndarray  # (C, 2) grid cells of the A* path
    cost: float  #: A* cost in cell units (length + λ·Σ(1 − m))
    method: str
    seed: int
    #: least SDF along the body cylinder's axis over the walkable samples (≥ the body radius: collision-free)
    min_clearance_m: float = float("nan")
    #: the start and goal asked for; they differ from the path's ends when a standing end (no yaw) was not
    #: walkable (inside furniture, against a wall) and the path stops at the nearest walkable cell instead
    requested: tuple[tuple[float, float], tuple[float, float]] | None = None

    @property
    def moved_m(self) -> tuple[float, float]:
        """How far the path's start and goal lie from those asked for (0 for ends that were kept)."""
        if self.requested is None:
            return 0.0, 0.0
        return (float(np.linalg.norm(self.xy[0] - self.requested[0])),
                float(np.linalg.norm(self.xy[-1] - self.requested[1])))

    @property
    def points(self) -> np.ndarray:
        """(P, 4): x, y, floor z, yaw."""
        return np.column_stack([self.xy, self.z, self.yaw])

    @property
    def xyz(self) -> np.ndarray:
        return np.column_stack([self.xy, self.z])

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.xy, axis=0), axis=1).sum())


def region_mask(floor: FloorMaps, regions: Sequence[Region], margin_m: float) -> np.ndarray:
    """Cells (nx, ny) bool inside any avoid-region grown by `margin_m`."""
    nx, ny = floor.walkable.shape
    mask = np.zeros((nx, ny), bool)
    if not regions:
        return mask
    ij = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    centres = floor.center_of(ij)
    for region in regions:
        r = np.asarray(region, dtype=np.float64)
        if r.shape == (4,):
            x0, y0, x1, y1 = r
            r = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        if r.ndim != 2 or r.shape[1] != 2 or len(r) < 3 or not np.isfinite(r).all():
            raise ConfigError(f"avoid-region {np.asarray(region).tolist()}: give a box (xmin, ymin, xmax, ymax) "
                              "or a polygon of at least 3 (x, y) points")
        mask |= MplPath(r).contains_points(centres).reshape(nx, ny)
    if margin_m > 0:
        mask |= ndimage.distance_transform_edt(~mask) * floor.cell_m <= margin_m
    return mask


def path_yaw(xy: np.ndarray) -> np.ndarray:
    """Anchor-convention yaw (P,) whose body front points along the polyline's direction."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    d = np.gradient(xy, axis=0)
    return np.arctan2(d[:, 0], -d[:, 1])


class Planner:
    """Everything one scene's queries share: the masked grid, A* buffers, the BPS lookup, mapper contexts."""

    def __init__(self, scene: PreprocessedScene, config: PlanConfig = DEFAULT_PLAN, avoid: Sequence[Region] = (),
                 mapper: NeuralMapper | None = None) -> None:
        self.scene, self.config, self.floor = scene, config, scene.floor
        self.avoid_mask = region_mask(self.floor, list(avoid), config.avoid_margin_m)
        self.walkable = self.floor.walkable & ~self.avoid_mask
        self.search = GridSearch(self.walkable, corner_cutting=config.corner_cutting)
        self.approaches = Approaches(scene, self.walkable, config, self.avoid_mask)
        self.labels = self.approaches.labels  # regions as A* connects them
        self._mapper = mapper
        self._ctx: torch.Tensor | None = None
        self._pre: torch.Tensor | None = None
        self._bps_index: np.ndarray | None = None
        self._m_index: np.ndarray | None = None
        self.mapper_sha256: str | None = None

    # --- feasibility maps m (nx, ny, 8) -------------------------------------------------------
    @property
    def mapper(self) -> NeuralMapper:
        if self._mapper is None:
            self._mapper, self.mapper_sha256 = load_mapper(self.config.checkpoint_dir)
        return self._mapper

    def bps_index(self) -> np.ndarray:
        """(nx, ny) index of the BPS cell nearest to each grid cell."""
        if self._bps_index is None:
            cells = self.scene.bps.cells
            owner = np.full(self.walkable.shape, -1, np.int64)
            owner[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
            _, (ii, jj) = ndimage.distance_transform_edt(owner < 0, return_indices=True)
            self._bps_index = owner[ii, jj]
        return self._bps_index

    def contexts(self) -> torch.Tensor:
        """Mapper context features (N, hidden) of all BPS cells, computed once per scene."""
        if self._ctx is None:
            with torch.no_grad(), single_thread():
                bps = torch.tensor(np.asarray(self.scene.bps.features), dtype=torch.float32)
                self._ctx = self.mapper.encode_context(bps)
        return self._ctx

    def neural_m(self, z: torch.Tensor) -> np.ndarray:
        """m (nx, ny, 8) for one latent (latent,): one decoder pass over the BPS cells nearest to a walkable
        cell (A* reads m only there), then a lookup."""
        if self._pre is None:
            idx = self.bps_index()
            used = np.unique(idx[self.walkable])
            remap = np.zeros(len(self.scene.bps.cells), np.int64)
            remap[used] = np.arange(len(used))
            self._m_index = remap[idx]
            self._pre = self.mapper.decoder_context(self.contexts()[used])
        return self.mapper.feasibility_from(self._pre, z)[self._m_index]

    def feasibility(self, method: str, seed: int, n_paths: int) -> list[np.ndarray | None]:
        """One m map per path (None for standard A*), drawn from `seed`."""
        shape = self.walkable.shape
        if method == "standard":
            return [None] * n_paths
        if method == "neural":
            z = self.mapper.sample_latents(n_paths, seed)
            return [self.neural_m(z[k]) for k in range(n_paths)]
        out = []
        for k in range(n_paths):
            rng = np.random.default_rng([seed, k])
            if method == "random":
                out.append(rng.random(shape + (8,), dtype=np.float32))
            elif method == "shared":
                out.append(np.broadcast_to(rng.random(8, dtype=np.float32), shape + (8,)))
            else:
                raise ConfigError(f"unknown planning method {method!r}; use one of: {', '.join(METHODS)}")
        return out

    # --- anchors -> cells ---------------------------------------------------------------------
    def snap(self, xy: np.ndarray, yaw: float | None, component: int | None, name: str,
             start: str, goal: str) -> tuple[np.ndarray, bool]:
        """Walkable cell (2,) for an anchor and whether it was off the grid (`approach.Approaches.find`):
        the nearest cell within `snap_max_m` whose connector a body can take, in front of the body first,
        in `component` when given."""
        found = self.approaches.find(xy, yaw, component)
        if found is None and component is not None:
            other = self.approaches.find(xy, yaw, None)
            if other is not None:
                raise UnreachableError(start, goal, "they lie in separate walkable regions")
        if found is None:
            raise UnreachableError(start, goal, f"the {name} has no walkable cell within {self.config.snap_max_m:g} m "
                                                "from which a body can reach it (walls or furniture in the way)")
        return found

    def shared_component(self, s_xy: np.ndarray, s_yaw: float | None, g_xy: np.ndarray,
                         g_yaw: float | None) -> int | None:
        """The largest walkable region from which a body reaches both ends (None when there is none: the
        snaps then say which end is cut off). An anchor between two regions (a bed with a floor on both
        sides, one walled off) is left on the side from which the next anchor can be reached."""
        near_goal = set(self.approaches.components_near(g_xy))
        for comp in self.approaches.components_near(s_xy):
            if comp in near_goal and self.approaches.find(s_xy, s_yaw, comp) is not None \
                    and self.approaches.find(g_xy, g_yaw, comp) is not None:
                return comp
        return None

    # --- one query ------------------------------------------------------------------------------
    def plan(self, start: Sequence[float], goal: Sequence[float], n_paths: int = 1, seed: int = 0,
             method: str = "neural", start_yaw: float | None = None,
             goal_yaw: float | None = None) -> list[PlannedPath]:
        if method not in METHODS:
            raise ConfigError(f"unknown planning method {method!r}; use one of: {', '.join(METHODS)}")
        if n_paths < 1:
            raise ConfigError(f"n_paths={n_paths}: must be >= 1")
        s_xy, g_xy = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
        s_name, g_name = _fmt(s_xy), _fmt(g_xy)
        requested = ((float(s_xy[0]), float(s_xy[1])), (float(g_xy[0]), float(g_xy[1])))
        if start_yaw is None:
            s_xy = self._standing_end(s_xy, "start", s_name, g_name)
        if goal_yaw is None:
            g_xy = self._standing_end(g_xy, "goal", s_name, g_name)
        s_cell, s_off = self.snap(s_xy, start_yaw, self.shared_component(s_xy, start_yaw, g_xy, goal_yaw),
                                  "start", s_name, g_name)
        comp = int(self.labels[s_cell[0], s_cell[1]])
        g_cell, g_off = self.snap(g_xy, goal_yaw, comp, "goal", s_name, g_name)
        if self.labels[g_cell[0], g_cell[1]] != comp:
            why = "an avoid-region cuts them apart" if self.avoid_mask.any() and \
                self._connected_without_avoid(s_cell, g_cell) else "they lie in separate walkable regions"
            raise UnreachableError(s_name, g_name, why)
        out = []
        for k, m in enumerate(self.feasibility(method, seed, n_paths)):
            cells, cost = self.search.search(tuple(s_cell), tuple(g_cell), m, self.config.lam)
            if cells is None:  # not expected once the components agree
                raise UnreachableError(s_name, g_name, "A* found no route")
            out.append(dataclasses.replace(self._polyline(cells, cost, s_xy, g_xy, s_off, g_off, method, seed),
                                           requested=requested))
        return out

    def _standing_end(self, xy: np.ndarray, name: str, start: str, goal: str) -> np.ndarray:
        """A path end where a person stands (no anchor yaw): `xy` itself when its cell is walkable, else the
        centre of the nearest walkable cell within `snap_max_m` (a point inside a bed or against a wall is
        not walked into through the furniture: the path stops beside it, and says so)."""
        ij = self.floor.cell_of(xy)
        nx, ny = self.walkable.shape
        if 0 <= ij[0] < nx and 0 <= ij[1] < ny and self.walkable[ij[0], ij[1]]:
            return xy
        cells = np.argwhere(self.walkable)
        if not len(cells):
            raise UnreachableError(start, goal, "the scene has no walkable cell")
        centres = self.floor.center_of(cells)
        dist = np.linalg.norm(centres - xy, axis=1)
        best = int(np.argmin(dist))
        if dist[best] > self.config.snap_max_m:
            raise UnreachableError(start, goal, f"the {name} has no walkable cell within {self.config.snap_max_m:g} m")
        moved = centres[best]
        log.warning("the %s %s is not walkable (inside furniture, a wall or off the floor): the paths %s at the "
                    "nearest walkable cell %s, %.2f m away", name, _fmt(xy), "start" if name == "start" else "end",
                    _fmt(moved), dist[best])
        return moved

    def plan_through(self, points_xy: np.ndarray, yaws: np.ndarray, seed: int,
                     method: str = "neural") -> list[PlannedPath]:
        """One path from each of N points `(N, 2)` to the next (the anchors of a sequence, facing `yaws (N,)`):
        N − 1 paths, path i drawn with seed `derive_seed(seed, "path", i)`."""
        return [self.plan(points_xy[i], points_xy[i + 1], 1, derive_seed(seed, "path", i), method,
                          start_yaw=float(yaws[i]), goal_yaw=float(yaws[i + 1]))[0]
                for i in range(len(points_xy) - 1)]

    def _connected_without_avoid(self, a: np.ndarray, b: np.ndarray) -> bool:
        labels = walkable_components(self.floor.walkable, self.config.corner_cutting)
        return labels[a[0], a[1]] == labels[b[0], b[1]] != 0

    def _polyline(self, cells: np.ndarray, cost: float, s_xy: np.ndarray, g_xy: np.ndarray, s_off: bool, g_off: bool,
                  method: str, seed: int) -> PlannedPath:
        """Cell centres → smoothed polyline (ends fixed), then straight links to the exact end points: inside
        the end cell for an end on the grid, a connector (flagged) for an off-grid anchor."""
        floor = dataclasses.replace(self.floor, walkable=self.walkable)
        centres = floor.center_of(cells)
        body = (smooth_on_walkable(floor, centres, self.config.smooth_m, self.config.step_m) if len(centres) > 1
                else centres)
        parts, flags = [], []
        if np.linalg.norm(s_xy - body[0]) > 1e-9:
            link = resample(np.stack([s_xy, body[0]]), self.config.step_m)[:-1]
            parts.append(link), flags.append(np.full(len(link), s_off))
        parts.append(body), flags.append(np.zeros(len(body), bool))
        if np.linalg.norm(g_xy - body[-1]) > 1e-9:
            link = resample(np.stack([body[-1], g_xy]), self.config.step_m)[1:]
            parts.append(link), flags.append(np.full(len(link), g_off))
        xy = np.concatenate(parts)
        ij = np.clip(floor.cell_of(xy), 0, np.array(self.walkable.shape) - 1)
        z = self.floor.ground_z[ij[:, 0], ij[:, 1]].astype(np.float64)
        z = np.where(np.isfinite(z), z, self.floor.floor_z)
        connector = np.concatenate(flags)
        return PlannedPath(xy=xy, z=z, yaw=path_yaw(xy), connector=connector, cells=cells, cost=cost, method=method,
                           seed=seed, min_clearance_m=self.cylinder_clearance(xy[~connector], z[~connector]))

    def cylinder_clearance(self, xy: np.ndarray, z: np.ndarray) -> float:
        """Least scene SDF at the body cylinder's axis (heights `step_m` … `body_height_m` above the ground,
        spaced by the radius) over samples (P, 2): at least `body_radius_m` means the cylinder touches nothing."""
        if not len(xy):
            return float("nan")
        pc = self.scene.config
        heights = np.arange(pc.step_m + pc.body_radius_m, pc.body_height_m - pc.body_radius_m + 1e-9, pc.body_radius_m)
        pts = np.concatenate([np.column_stack([xy, z + h]) for h in heights])
        return float(self.scene.sdf.query(pts).min())


def _fmt(xy: np.ndarray) -> str:
    return f"({xy[0]:.2f}, {xy[1]:.2f})"


def plan(scene: PreprocessedScene, start: Sequence[float], goal: Sequence[float], n_paths: int = 1, seed: int = 0,
         config: PlanConfig = DEFAULT_PLAN, method: str = "neural", avoid: Sequence[Region] = (),
         start_yaw: float | None = None, goal_yaw: float | None = None,
         mapper: NeuralMapper | None = None) -> list[PlannedPath]:
    """`n_paths` paths from `start` to `goal` (world x, y in metres) in a preprocessed scene.

    method: "neural" (Neural Mapper, one latent per path), "standard" (plain A*), "random"
    (independent random m per cell), "shared" (one random m vector for all cells). `avoid`: boxes
    (xmin, ymin, xmax, ymax) or polygons (K, 2) that paths must not enter. `start_yaw` / `goal_yaw`:
    the anchors' yaws, used to connect off-grid anchors on the side the body faces. The same inputs
    and seed give the same paths. Raises `UnreachableError` naming both ends when there is no route.
    """
    return Planner(scene, config, avoid, mapper).plan(start, goal, n_paths, seed, method, start_yaw, goal_yaw)


def save_paths(paths: Sequence[PlannedPath], out: str | os.PathLike, meta: dict | None = None) -> tuple[Path, Path]:
    """Write `<out>/paths.npz` (`path_<k>` (P, 4) x, y, z, yaw; `connector_<k>`; `cells_<k>`) and
    `<out>/paths.json` (per path: method, seed, length, cost; plus `meta`), atomically."""
    from scenemotion.io.atomic import atomic_path, write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    for k, p in enumerate(paths):
        arrays[f"path_{k}"] = p.points.astype(np.float32)
        arrays[f"connector_{k}"] = p.connector
        arrays[f"cells_{k}"] = p.cells.astype(np.int32)
    npz = out / "paths.npz"
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    js = out / "paths.json"
    write_json_atomic(js, {"meta": meta or {}, "paths": [
        {"method": p.method, "seed": p.seed, "length_m": round(p.length_m, 4), "cost": round(p.cost, 4),
         "min_clearance_m": round(p.min_clearance_m, 4) if np.isfinite(p.min_clearance_m) else None,
         "samples": len(p.xy), "start": p.xy[0].round(4).tolist(), "goal": p.xy[-1].round(4).tolist(),
         **_moved_ends(p)}
        for p in paths]})
    return npz, js


def _moved_ends(path: PlannedPath) -> dict[str, object]:
    """paths.json fields for ends moved off unwalkable points: what was asked for and how far it lies."""
    fields: dict[str, object] = {}
    for which, asked, moved in zip(("start", "goal"), path.requested or ((), ()), path.moved_m):
        if moved > 1e-6:
            fields[f"requested_{which}"] = [round(float(v), 4) for v in asked]
            fields[f"{which}_moved_m"] = round(moved, 4)
    return fields
