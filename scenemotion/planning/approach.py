"""How a body gets from the walkable floor to an anchor off it (a seat, a bed): the approach cell and its
connector, collision-checked like every other piece of a path.

An anchor's pelvis rarely stands on a walkable cell (a seat, a bed, the floor right beside furniture).
Its *approach* is a walkable cell within `snap_max_m` whose straight connector to the anchor a body can
take. Along the whole connector the upper body must pass (`UPPER_HEIGHTS_M`: walls, closed boxes and
tall furniture block it); and a whole body, ankles to head (`BODY_HEIGHTS_M`, `CLEAR_M` of free space
around the axis in the room's SDF), must pass everywhere except over the anchor's own support — the
seat or bed top it rests on (`support_patch`) — and within `NEAR_M` of it, where the body bends down
onto it and its legs reach past the seat's edge. So a body reaches over its own bed, not over a desk or
through a wall. No connector enters an avoid-region. Cells are tried nearest first, on the side the body
faces first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from scenemotion.config import DEFAULT_PLAN, PlanConfig
from scenemotion.geometry.preprocessed import PreprocessedScene

#: heights above the floor where the connector, away from the anchor, must clear a body
BODY_HEIGHTS_M = (0.3, 0.55, 0.8, 1.05, 1.3, 1.55)
#: heights above the floor where the connector, near the anchor, must be free (the body bends onto a seat)
UPPER_HEIGHTS_M = (1.1, 1.35, 1.6)
CLEAR_M = 0.08  #: free space around the connector's axis at body heights (a body turns sideways to pass)
UPPER_CLEAR_M = 0.02  #: ... and at the upper heights near the anchor
NEAR_M = 0.3  #: within this of the anchor only the upper body must pass
PATCH_TOLERANCE_M = 0.2  #: a support patch: connected cells whose top surface is at most this far above the
PATCH_MIN_HEIGHT_M = 0.15  #: anchor's (a bumpy mattress, pillows; not a backrest or headboard) and at least this
#: high above the floor (the floor itself is no patch)
SAMPLE_M = 0.05  #: connector sample spacing
MAX_TRIES = 48  #: cells tried per anchor, nearest first


def walkable_components(walkable: np.ndarray, corner_cutting: bool = False) -> np.ndarray:
    """Labels (nx, ny) of the walkable regions as A* connects them: 4-connected without corner cutting
    (a diagonal step needs both of its orthogonal neighbours walkable), 8-connected with it; 0 = not walkable."""
    structure = np.ones((3, 3)) if corner_cutting else np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    labels, _ = ndimage.label(walkable, structure=structure)
    return labels


def facing_vector(yaw: float) -> np.ndarray:
    """The horizontal direction (2,) a body at `yaw` faces (the rest body faces −y)."""
    return np.array([np.sin(yaw), -np.cos(yaw)])


@dataclass
class Approaches:
    """Approach cells of anchors on one walkability grid (the planner's, with its avoid-regions)."""

    scene: PreprocessedScene
    walkable: np.ndarray
    config: PlanConfig = DEFAULT_PLAN
    avoid: np.ndarray | None = None  #: (nx, ny) cells of avoid-regions: no connector crosses them either
    labels: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.labels = walkable_components(self.walkable, self.config.corner_cutting)
        self._cells = np.argwhere(self.walkable)

    def largest_component(self) -> int:
        """The label of the largest walkable region (0 when there is none)."""
        sizes = np.bincount(self.labels.ravel())
        sizes[0] = 0
        return int(np.argmax(sizes)) if len(sizes) > 1 else 0

    def component_of(self, ij: np.ndarray) -> int:
        """The walkable region of cell `ij` (0: not walkable)."""
        return int(self.labels[int(ij[0]), int(ij[1])])

    def components_near(self, xy: np.ndarray) -> list[int]:
        """The walkable regions with a cell within `snap_max_m` of `xy`, largest first."""
        if not len(self._cells):
            return []
        near = np.linalg.norm(self.scene.floor.center_of(self._cells) - np.asarray(xy, np.float64)[:2], axis=1)
        cells = self._cells[near <= self.config.snap_max_m]
        found = np.unique(self.labels[cells[:, 0], cells[:, 1]])
        sizes = np.bincount(self.labels.ravel())
        return [int(c) for c in sorted(found, key=lambda c: (-sizes[c], c))]

    def support_patch(self, xy: np.ndarray) -> np.ndarray:
        """(nx, ny) bool: the seat or bed top under `xy` — connected cells whose top surface is above the floor
        (PATCH_MIN_HEIGHT_M) and at most PATCH_TOLERANCE_M above the surface there — or nothing when `xy`
        is over the floor."""
        floor = self.scene.floor
        nx, ny = self.walkable.shape
        i, j = np.clip(floor.cell_of(np.asarray(xy, np.float64)[:2]), 0, [nx - 1, ny - 1])
        h = floor.surface_z[i, j]
        if not np.isfinite(h) or h - floor.floor_z < PATCH_MIN_HEIGHT_M:
            return np.zeros((nx, ny), bool)
        top = floor.surface_z - floor.floor_z
        level = np.isfinite(top) & (top >= PATCH_MIN_HEIGHT_M) & (floor.surface_z <= h + PATCH_TOLERANCE_M)
        patch, _ = ndimage.label(level, structure=np.ones((3, 3)))
        return patch == patch[i, j]

    def connector_clear(self, cell_xy: np.ndarray, anchor_xy: np.ndarray,
                        support: np.ndarray | None = None) -> np.ndarray:
        """Whether each connector from cell centres (M, 2) to the anchor (2,) passes (module docstring);
        `support`: the anchor's support patch (default: `support_patch(anchor_xy)`)."""
        floor = self.scene.floor
        anchor_xy = np.asarray(anchor_xy, np.float64)[:2]
        support = self.support_patch(anchor_xy) if support is None else support
        cell_xy = np.asarray(cell_xy, np.float64).reshape(-1, 2)
        length = np.linalg.norm(cell_xy - anchor_xy, axis=1)
        n = max(2, int(np.ceil(length.max() / SAMPLE_M)) + 1) if len(length) else 2
        u = np.linspace(0.0, 1.0, n)
        pts = cell_xy[:, None, :] + u[None, :, None] * (anchor_xy - cell_xy)[:, None, :]  # (M, n, 2)
        nx, ny = support.shape
        if support.any():  # the body comes within CLEAR_M of its furniture's side as it gets onto it
            grow = int(np.ceil(CLEAR_M / floor.cell_m)) + 1
            support = ndimage.binary_dilation(support, structure=np.ones((3, 3)), iterations=grow)
        ij = np.clip(floor.cell_of(pts), 0, [nx - 1, ny - 1])
        bends = (np.linalg.norm(pts - anchor_xy, axis=-1) <= NEAR_M) | support[ij[..., 0], ij[..., 1]]
        ok = np.ones(len(cell_xy), bool)
        if self.avoid is not None and self.avoid.any():
            ok &= ~self.avoid[ij[..., 0], ij[..., 1]].any(axis=1)
        for heights, clear, where in ((BODY_HEIGHTS_M, CLEAR_M, ~bends), (UPPER_HEIGHTS_M, UPPER_CLEAR_M, None)):
            z = floor.floor_z + np.asarray(heights)
            p3 = np.concatenate([np.broadcast_to(pts[:, :, None, :], (*pts.shape[:2], len(z), 2)),
                                 np.broadcast_to(z[None, None, :, None], (*pts.shape[:2], len(z), 1))], -1)
            blocked = self.scene.sdf.query(p3).min(axis=-1) < clear  # (M, n)
            ok &= ~(blocked if where is None else blocked & where).any(axis=1)
        return ok

    def find(self, xy: np.ndarray, yaw: float | None = None,
             component: int | None = None) -> tuple[np.ndarray, bool] | None:
        """(walkable cell (2,), whether the anchor was off the grid) for an anchor at `xy`, or None when no
        cell within `snap_max_m` (in `component`, when given) has a passable connector. Cells in front of
        the body (within ±60° of `yaw`) come first, then its front half, then the rest, each nearest first."""
        xy = np.asarray(xy, np.float64)[:2]
        floor = self.scene.floor
        ij = floor.cell_of(xy)
        nx, ny = self.walkable.shape
        if 0 <= ij[0] < nx and 0 <= ij[1] < ny and self.walkable[ij[0], ij[1]] and \
                (component is None or self.labels[ij[0], ij[1]] == component):
            return ij, False
        if not len(self._cells):
            return None
        cand = self._cells
        offset = floor.center_of(cand) - xy
        dist = np.linalg.norm(offset, axis=1)
        keep = dist <= self.config.snap_max_m
        if component is not None:
            keep &= self.labels[cand[:, 0], cand[:, 1]] == component
        cand, offset, dist = cand[keep], offset[keep], dist[keep]
        if not len(cand):
            return None
        score = dist.copy()
        if yaw is not None:
            cos = offset @ facing_vector(yaw) / np.maximum(dist, 1e-9)
            score += 100.0 * (cos < 0.5) + 100.0 * (cos <= 0)
        order = np.argsort(score, kind="stable")[:MAX_TRIES]
        clear = self.connector_clear(floor.center_of(cand[order]), xy)
        if not clear.any():
            return None
        return cand[order[int(np.argmax(clear))]], True

    def reachable(self, xy: np.ndarray, component: int | None = None) -> np.ndarray:
        """Whether anchors at `xy` (P, 2) have an approach (in `component`, default the largest region), (P,)."""
        component = self.largest_component() if component is None else component
        return np.array([self.find(p, None, component) is not None for p in np.asarray(xy).reshape(-1, 2)])
