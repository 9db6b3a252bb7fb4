"""Scene-conditioned anchor placing (paper §3.2): candidates on the grid × yaws, POSA-like scores,
the same-action penalty S, and sampling among the best candidates with the seed.

A candidate is where the pose's contact point (centroid of the action's contact part, x/y) goes
and which of the `yaws` headings it takes; its height puts the contact part's lowest vertex on the
support surface (floor, seat or bed top from the floor maps). All candidates × yaws of one pose are
scored in one vectorised SDF lookup.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numba
import numpy as np
import torch
from scipy import ndimage
from scipy.spatial import cKDTree

from scenemotion.anchors.actions import ALLOWED_LABELS, SUPPORT
from scenemotion.config import AnchorConfig
from scenemotion.errors import NoPlacementError
from scenemotion.geometry.preprocessed import PreprocessedScene

#: a vertex outside the room counts as this deep inside the scene
OUTSIDE_DEPTH_M = 0.1


@dataclass
class SceneContext:
    """What placement needs of a preprocessed scene, with lookups built once."""

    scene: PreprocessedScene
    name: str = "<scene>"
    _masks: dict = field(default_factory=dict, repr=False)

    @cached_property
    def bps_tree(self) -> cKDTree:
        return cKDTree(self.scene.bps.centers[:, :2])

    @cached_property
    def torch_sdf(self):  # noqa: ANN201 - TorchSDF, imported lazily
        from scenemotion.geometry.sdf_torch import TorchSDF

        return TorchSDF(self.scene.sdf)

    @cached_property
    def sdf_lookup(self):  # noqa: ANN201 - GridSampleSDF, imported lazily
        """The differentiable SDF lookup the optimisers call: TorchSDF's values and gradients, one `grid_sample`."""
        from scenemotion.geometry.sdf_torch import GridSampleSDF

        return GridSampleSDF(self.torch_sdf)

    @cached_property
    def no_floor(self) -> np.ndarray:
        """(nx, ny) bool: columns with no floor below (outside the room, inside walls)."""
        return ~np.isfinite(self.scene.floor.ground_z)

    @cached_property
    def allowed_label_ids(self) -> dict[str, np.ndarray]:
        names = {v: int(k) for k, v in self.scene.label_names.items()}
        return {a: np.array([names[n] for n in labels if n in names], dtype=np.int64)
                for a, labels in ALLOWED_LABELS.items()}

    def bps_feature(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """BPS features (N, n_basis) of the nearest BPS cells to points (N, 2), and those cells' centres (N, 3)."""
        _, idx = self.bps_tree.query(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        return self.scene.bps.features[idx], self.scene.bps.centers[idx]

    def support_height(self, action: str, xy: np.ndarray, config: AnchorConfig) -> tuple[np.ndarray, np.ndarray]:
        """Support surface height (N,) under points (N, 2) for `action`, and whether it is a valid support (N,)."""
        floor = self.scene.floor
        ij = floor.cell_of(np.asarray(xy).reshape(-1, 2))
        nx, ny = floor.walkable.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        ij = np.clip(ij, 0, [nx - 1, ny - 1])
        kind = SUPPORT[action]
        h = (floor.ground_z if kind == "floor" else floor.surface_z)[ij[:, 0], ij[:, 1]].astype(np.float64)
        return h, inside & self.support_mask(kind, config)[ij[:, 0], ij[:, 1]]

    def support_mask(self, kind: str, config: AnchorConfig) -> np.ndarray:
        """(nx, ny) bool: cells that can carry `kind` ("floor", "seat", "bed").

        Floor: walkable cells. Seat / bed: surface heights within the band, in connected patches of at
        least `seat_min_area_m2` / `lie_min_area_m2`; a bed also about a body long and a torso wide
        (`lie_min_length_m`, `lie_min_width_m`: a chair seat or a coffee table is not a bed). When the scene
        has semantics naming furniture a kind may rest on (ALLOWED_LABELS), only surfaces with those labels.
        """
        key = (kind, config.seat_band_m, config.lie_band_m, config.seat_min_area_m2, config.lie_min_area_m2,
               config.lie_min_length_m, config.lie_min_width_m)
        if key not in self._masks:
            floor = self.scene.floor
            if kind == "floor":
                mask = floor.walkable & np.isfinite(floor.ground_z)
            else:
                lo, hi = config.seat_band_m if kind == "seat" else config.lie_band_m
                above = floor.surface_z - floor.floor_z
                mask = np.isfinite(above) & (above >= lo) & (above <= hi)
                labelled = self.surface_labels_allowed("sit" if kind == "seat" else "lie")
                if labelled is not None:
                    mask &= labelled
                comp, n = ndimage.label(mask)
                area = np.bincount(comp.ravel(), minlength=n + 1) * floor.cell_m ** 2
                min_area = config.seat_min_area_m2 if kind == "seat" else config.lie_min_area_m2
                big = area >= min_area
                if kind == "bed":
                    big &= _patch_extents_fit(comp, n, floor.cell_m, config.lie_min_length_m, config.lie_min_width_m)
                mask = mask & big[comp]
            self._masks[key] = mask
        return self._masks[key]

    @cached_property
    def surface_label_map(self) -> np.ndarray | None:
        """(nx, ny) label of the top surface of each column (the face nearest to the voxel just below it),
        -1 where there is none; None without semantics."""
        pre = self.scene
        if pre.labels is None:
            return None
        spec, floor = pre.sdf.spec, pre.floor
        top = np.where(np.isfinite(floor.surface_z), floor.surface_z, floor.floor_z) - 0.02
        k = np.clip(np.rint((top - spec.origin[2]) / spec.voxel_m).astype(np.int64), 0, spec.shape[2] - 1)
        ii, jj = np.indices(k.shape)
        out = pre.labels[ii, jj, k].astype(np.int64)
        return np.where(np.isfinite(floor.surface_z), out, -1)

    def surface_labels_allowed(self, action: str) -> np.ndarray | None:
        """(nx, ny) bool: columns whose top surface carries a label `action` may rest on; None when the
        scene has no semantics or none of those labels (then geometry alone decides)."""
        labels, allowed = self.surface_label_map, self.allowed_label_ids.get(action)
        if labels is None or allowed is None or not len(allowed):
            return None
        ok = np.isin(labels, allowed)
        return ok if ok.any() else None


def _patch_extents_fit(comp: np.ndarray, n: int, cell_m: float, length_m: float, width_m: float) -> np.ndarray:
    """(n + 1,) bool: whether patch k's principal extents (from its cells' covariance, a rectangle of the
    same second moments) are at least `length_m` × `width_m`; index 0 (no patch) False."""
    fit = np.zeros(n + 1, dtype=bool)
    for k in range(1, n + 1):
        ij = np.argwhere(comp == k).astype(np.float64) * cell_m
        if len(ij) < 3:
            continue
        ev = np.sort(np.linalg.eigvalsh(np.cov(ij.T)))[::-1]
        extent = np.sqrt(12.0 * np.clip(ev, 0, None)) + cell_m  # a uniform rectangle of side L has variance L²/12
        fit[k] = extent[0] >= length_m and extent[1] >= width_m
    return fit


def candidate_nodes(ctx: SceneContext, action: str, config: AnchorConfig,
                    target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Translation candidates for `action`: contact points (C, 2) on the stride grid and their support heights (C,),
    inside `target` (an (nx, ny) mask of the target furniture's columns) when given.

    Raises NoPlacementError when the scene (or the target) has no support surface for the action.
    """
    floor = ctx.scene.floor
    step = max(1, int(round(config.candidate_stride_m / floor.cell_m)))
    nx, ny = floor.walkable.shape
    ii, jj = np.meshgrid(np.arange(0, nx, step), np.arange(0, ny, step), indexing="ij")
    ij = np.stack([ii.ravel(), jj.ravel()], axis=1)
    xy = floor.center_of(ij)
    h, ok = ctx.support_height(action, xy, config)
    if target is not None:
        ok &= target[np.clip(ij[:, 0], 0, nx - 1), np.clip(ij[:, 1], 0, ny - 1)]
    if not ok.any():
        kind = SUPPORT[action]
        if kind == "floor":
            problem = "no walkable floor"
        else:
            lo, hi = config.seat_band_m if kind == "seat" else config.lie_band_m
            what = "seat" if kind == "seat" else "bed or sofa"
            area = config.seat_min_area_m2 if kind == "seat" else config.lie_min_area_m2
            problem = f"no {what}: no surface of {area:g} m² or more {lo:.2f}-{hi:.2f} m above the floor"
            if kind == "bed":
                problem += (f", {config.lie_min_length_m:g} m long and {config.lie_min_width_m:g} m wide "
                            "(a body's length: a coffee table or an armchair is not a bed)")
        if target is not None:
            problem += " in the target furniture"
        raise NoPlacementError(action, ctx.name, problem)
    return xy[ok], h[ok]


@dataclass(frozen=True)
class PoseTemplate:
    """One pose in its canonical frame (pelvis at the origin, heading 0): what placement moves around."""

    vertices: np.ndarray  #: (V, 3)
    contact: np.ndarray  #: (Vc,) vertex indices of the action's contact part
    action: str

    @property
    def contact_xy(self) -> np.ndarray:
        return self.vertices[self.contact, :2].mean(0)

    @property
    def contact_min_z(self) -> float:
        return float(self.vertices[self.contact, 2].min())


def yaw_angles(n: int) -> np.ndarray:
    return 2 * np.pi * np.arange(n) / n


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about +z."""
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def transl_for(template: PoseTemplate, contact_xy: np.ndarray, height: np.ndarray, yaw: np.ndarray,
               gap_m: float) -> np.ndarray:
    """Pelvis positions (..., 3) putting the contact point at `contact_xy` (..., 2) on `height` (...,), heading `yaw`."""
    c = template.contact_xy
    cos, sin = np.cos(yaw), np.sin(yaw)
    cxy = np.stack([cos * c[0] - sin * c[1], sin * c[0] + cos * c[1]], -1)
    return np.concatenate([contact_xy - cxy, (height + gap_m - template.contact_min_z)[..., None]], -1)


@dataclass(frozen=True)
class ScoredCandidates:
    """All candidates of one pose: coarse scores (C, Y) (lower is better), validity (C, Y), and their terms.

    Coarse terms use the nearest SDF voxel on every `score_vertex_stride`-th vertex; `select_candidate`
    re-scores its shortlist exactly (trilinear SDF, every vertex) before drawing.
    """

    template: PoseTemplate
    nodes: np.ndarray  #: (C, 2) contact points
    heights: np.ndarray  #: (C,)
    yaws: np.ndarray  #: (Y,)
    score: np.ndarray  #: (C, Y)
    valid: np.ndarray  #: (C, Y)
    contact_m: np.ndarray  #: (C, Y) mean |SDF| of the contact vertices
    penetration_m: np.ndarray  #: (C, Y) mean penetration depth of the scored vertices
    semantic: np.ndarray  #: (C, Y) share of contact vertices touching a wrong label


def _pair_points(template: PoseTemplate, vertex_idx: np.ndarray, nodes: np.ndarray, heights: np.ndarray,
                 yaws: np.ndarray, config: AnchorConfig) -> np.ndarray:
    """World points (P, S, 3) of vertices `vertex_idx` for P candidate pairs (nodes (P, 2), heights (P,), yaws (P,))."""
    rot = rot_z(yaws)  # (P, 3, 3)
    v = np.einsum("pij,sj->psi", rot, template.vertices[vertex_idx])
    t = transl_for(template, nodes, heights, yaws, config.contact_gap_m)
    return v + t[:, None, :]


def _terms(ctx: SceneContext, points: np.ndarray, is_contact: np.ndarray, action: str, exact: bool,
           config: AnchorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(contact_m, penetration_m, semantic, on_support, deepest_m) of candidate bodies `points` (..., S, 3);
    `deepest_m`: how far the deepest vertex is inside the scene (0 when none is).

    For "lie" the semantic term also counts, times `w_support / w_semantic`, the share of vertices
    that are not over the bed / sofa (a body lying across the bed's end, half in the air); `on_support` is
    the share that is (1 for other actions), and a lie candidate needs `lie_min_on_support` of it.

    Coarse (`exact=False`): the nearest SDF voxel (`score_candidates` runs its compiled twin, `_coarse_terms`; this
    is that one's reference); exact: trilinear. The floor maps share the SDF
    grid's x/y samples, so the voxel index also gives the floor-map cell.
    """
    spec = ctx.scene.sdf.spec
    values = ctx.scene.sdf.values
    nx, ny, nz = values.shape
    u = np.rint((points - spec.origin.astype(np.float32)) / np.float32(spec.voxel_m)).astype(np.int32)
    np.clip(u, 0, np.array([nx - 1, ny - 1, nz - 1], dtype=np.int32), out=u)
    flat = (u[..., 0] * ny + u[..., 1]) * nz + u[..., 2]
    d = ctx.scene.sdf.query(points) if exact else values.ravel()[flat]
    dc = d[..., is_contact]
    contact = np.abs(dc).mean(-1)
    # a vertex outside the room (behind a wall, under the floor) counts as deep in, however near the wall
    region = ctx.scene.sdf.region
    outside = (region.ravel()[flat] == 2) if region is not None else ctx.no_floor.ravel()[u[..., 0] * ny + u[..., 1]]
    pen = np.where(outside, OUTSIDE_DEPTH_M, np.maximum(-d, 0.0)).mean(-1)
    sem = np.zeros_like(contact)
    labels = ctx.scene.labels
    allowed = ctx.allowed_label_ids.get(action, np.zeros(0, np.int64))
    if labels is not None and len(allowed):
        lab = labels.ravel()[flat[..., is_contact]]
        near = np.abs(dc) < 0.05
        wrong = near & ~np.isin(lab, allowed)
        sem = wrong.sum(-1) / np.maximum(near.sum(-1), 1)
    on_support = np.ones_like(contact)
    if SUPPORT[action] == "bed":
        over = ctx.support_mask("bed", config).ravel()[u[..., 0] * ny + u[..., 1]]
        on_support = over.mean(-1)
        if config.w_support > 0:
            sem = sem + (config.w_support / max(config.w_semantic, 1e-9)) * (1.0 - on_support)
        # a lying body rests whole on its bed: a limb far from every surface (a leg raised in the air) costs
        sem = sem + (config.w_floating / max(config.w_semantic, 1e-9)) * np.maximum(d - config.lie_float_m, 0.0).mean(-1)
    return contact, pen, sem, on_support, np.maximum(-d, 0.0).max(-1)


def _coarse_terms(ctx: SceneContext, rotated: np.ndarray, transl: np.ndarray, yaw_of: np.ndarray,
                  is_contact: np.ndarray, action: str, config: AnchorConfig, contact: np.ndarray, pen: np.ndarray,
                  sem: np.ndarray, on_support: np.ndarray) -> None:
    """`_terms` with `exact=False` of the candidate bodies `rotated[yaw_of[n]] + transl[n]` (`rotated (Y, S, 3)`,
    `transl (N, 3)` float32) into `contact`, `pen`, `sem`, `on_support (N,)`, in one compiled loop: the same
    voxel per vertex, the same terms, summed in float64 (numpy summed the float32 lookups in float32)."""
    spec, scene = ctx.scene.sdf.spec, ctx.scene
    empty3 = np.zeros((0, 0, 0), np.uint8)
    region = scene.sdf.region if scene.sdf.region is not None else empty3
    allowed = ctx.allowed_label_ids.get(action, np.zeros(0, np.int64))
    labels = scene.labels if scene.labels is not None and len(allowed) else np.zeros((0, 0, 0), np.int16)
    lie = SUPPORT[action] == "bed"
    bed = ctx.support_mask("bed", config) if lie else np.zeros((0, 0), bool)
    ratio = 1.0 / max(config.w_semantic, 1e-9)
    _candidate_terms(rotated, transl, np.asarray(yaw_of, np.int64), is_contact, spec.origin.astype(np.float32),
                     np.float32(spec.voxel_m), scene.sdf.values, region, ctx.no_floor, labels,
                     np.asarray(allowed, np.int64), bed, config.w_support * ratio, config.w_floating * ratio,
                     float(config.lie_float_m), float(OUTSIDE_DEPTH_M), contact, pen, sem, on_support)


@numba.njit(cache=True)
def _candidate_terms(rotated, transl, yaw_of, is_contact, origin, voxel, values, region, no_floor, labels, allowed,
                     bed, w_support, w_floating, lie_float_m, outside_depth_m, contact, pen, sem, on_support):
    nx, ny, nz = values.shape
    n_vert = rotated.shape[1]
    use_region, use_labels, lie = region.size > 0, labels.size > 0, bed.size > 0
    n_contact = 0
    for s in range(n_vert):
        n_contact += is_contact[s]
    for n in range(transl.shape[0]):
        y = yaw_of[n]
        c_sum, p_sum, f_sum = 0.0, 0.0, 0.0
        near, wrong, over = 0, 0, 0
        for s in range(n_vert):
            # the voxel nearest to the vertex, in float32 as numpy computes it
            i = min(max(int(np.rint((rotated[y, s, 0] + transl[n, 0] - origin[0]) / voxel)), 0), nx - 1)
            j = min(max(int(np.rint((rotated[y, s, 1] + transl[n, 1] - origin[1]) / voxel)), 0), ny - 1)
            k = min(max(int(np.rint((rotated[y, s, 2] + transl[n, 2] - origin[2]) / voxel)), 0), nz - 1)
            d = np.float64(values[i, j, k])
            outside = region[i, j, k] == 2 if use_region else no_floor[i, j]
            p_sum += outside_depth_m if outside else max(-d, 0.0)
            if is_contact[s]:
                c_sum += abs(d)
                if use_labels and abs(d) < 0.05:
                    near += 1
                    lab = labels[i, j, k]
                    hit = False
                    for a in allowed:
                        if lab == a:
                            hit = True
                            break
                    wrong += not hit
            if lie:
                over += bed[i, j]
                f_sum += max(d - lie_float_m, 0.0)
        contact[n] = c_sum / max(n_contact, 1)
        pen[n] = p_sum / n_vert
        sem[n] = wrong / max(near, 1) if use_labels else 0.0
        on_support[n] = over / n_vert if lie else 1.0
        if lie:
            sem[n] += w_support * (1.0 - on_support[n]) + w_floating * f_sum / n_vert


def _combine(contact: np.ndarray, pen: np.ndarray, sem: np.ndarray, config: AnchorConfig) -> np.ndarray:
    return config.w_contact * contact + config.w_penetration * pen + config.w_semantic * sem


def score_candidates(ctx: SceneContext, template: PoseTemplate, config: AnchorConfig,
                     target: np.ndarray | None = None) -> ScoredCandidates:
    """Coarse POSA-like score of every candidate × yaw for one pose (inside `target` when given), in one compiled
    pass (`_coarse_terms`)."""
    nodes, heights = candidate_nodes(ctx, template.action, config, target)
    yaws = yaw_angles(config.yaws)
    V = len(template.vertices)
    scored = np.union1d(np.arange(0, V, config.score_vertex_stride), template.contact)
    is_contact = np.isin(scored, template.contact)
    C, Y = len(nodes), len(yaws)
    yy = np.tile(np.arange(Y), C)  # the yaw of each candidate, candidates × yaws in C order
    contact, pen, sem, on = (np.empty(C * Y) for _ in range(4))
    rotated = np.einsum("yij,sj->ysi", rot_z(yaws), template.vertices[scored]).astype(np.float32)  # (Y, S, 3)
    transl = transl_for(template, nodes[:, None, :], np.broadcast_to(heights[:, None], (C, Y)), yaws[None, :],
                        config.contact_gap_m).reshape(C * Y, 3).astype(np.float32)
    _coarse_terms(ctx, rotated, transl, yy, is_contact, template.action, config, contact, pen, sem, on)
    shape = (C, Y)
    contact, pen, sem, on = contact.reshape(shape), pen.reshape(shape), sem.reshape(shape), on.reshape(shape)
    score = _combine(contact, pen, sem, config)
    valid = (pen <= config.max_penetration_m) & (on >= _min_on_support(template.action, config))
    return ScoredCandidates(template, nodes, heights, yaws, score, valid, contact, pen, sem)


def exact_scores(ctx: SceneContext, cands: ScoredCandidates, flat_idx: np.ndarray,
                 config: AnchorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Exact (trilinear, all vertices) scores (P,) and validity (P,) of candidates `flat_idx` (indices into (C, Y)):
    valid when the mean penetration, the share over a bed (lie) and the deepest vertex (`max_depth_m`: a shin
    through a sofa's armrest hardly moves the mean) are within bounds."""
    c, y = np.divmod(flat_idx, len(cands.yaws))
    tpl = cands.template
    allv = np.arange(len(tpl.vertices))
    pts = _pair_points(tpl, allv, cands.nodes[c], cands.heights[c], cands.yaws[y], config)
    contact, pen, sem, on, deepest = _terms(ctx, pts, np.isin(allv, tpl.contact), tpl.action, True, config)
    valid = ((pen <= config.max_penetration_m) & (on >= _min_on_support(tpl.action, config))
             & (deepest <= config.max_depth_m))
    return _combine(contact, pen, sem, config), valid


def _min_on_support(action: str, config: AnchorConfig) -> float:
    return config.lie_min_on_support if SUPPORT[action] == "bed" else 0.0


def same_action_penalty(nodes: np.ndarray, placed_xy: np.ndarray, config: AnchorConfig) -> np.ndarray:
    """The paper's S, (C,): a Gaussian bump of height `w_same_action` around placed same-action contact points.

    The max over the placed anchors, not the sum, so S stays bounded: once every good place is taken,
    the placement score decides again instead of S pushing anchors ever further into poor places.
    """
    if len(placed_xy) == 0:
        return np.zeros(len(nodes))
    d2 = ((nodes[:, None, :] - np.asarray(placed_xy)[None, :, :]) ** 2).sum(-1)
    return config.w_same_action * np.exp(-d2 / (2 * config.same_action_radius_m ** 2)).max(1)


#: the exact re-score looks at this many times top_k of the coarse ranking
SHORTLIST_FACTOR = 4


#: reachability is checked on shortlists of this many candidates at a time, best first
REACH_WINDOW = 40

Reachable = Callable[[np.ndarray], np.ndarray]  #: pelvis positions (P, 2) -> whether a body can get there (P,)


def select_candidate(ctx: SceneContext, cands: ScoredCandidates, placed_xy: np.ndarray, config: AnchorConfig,
                     generator: torch.Generator, use_penalty: bool | None = None,
                     reachable: Reachable | None = None) -> tuple[int, int, float]:
    """(node index, yaw index, exact score) drawn among the `top_k` best valid candidates, softmax(-score / T).

    `placed_xy` (M, 2): contact points of anchors already placed with the same action (for S). The
    coarse ranking (with S) gives a shortlist of SHORTLIST_FACTOR × top_k, re-scored exactly. With
    `reachable`, only candidates whose pelvis a body can reach from the walkable floor count; when the
    shortlist has none, the ranking is walked on, REACH_WINDOW at a time, until some are found.
    """
    action = cands.template.action
    use_penalty = config.same_action_penalty if use_penalty is None else use_penalty
    penalty = same_action_penalty(cands.nodes, placed_xy, config) if use_penalty else np.zeros(len(cands.nodes))
    total = cands.score + penalty[:, None]
    total[~cands.valid] = np.inf
    flat = total.ravel()
    finite = np.flatnonzero(np.isfinite(flat))
    if len(finite) == 0:
        problem = f"every candidate penetrates the scene by more than {config.max_penetration_m * 100:.0f} mm on average"
        if SUPPORT[action] == "bed":
            problem += f" or has less than {100 * config.lie_min_on_support:.0f} % of the body over its bed or sofa"
        raise NoPlacementError(action, ctx.name, problem, pose_dependent=True)
    ranked = finite[np.argsort(flat[finite], kind="stable")]
    short = ranked[:SHORTLIST_FACTOR * config.top_k]
    exact, ok = exact_scores(ctx, cands, short, config)
    exact = exact + penalty[short // len(cands.yaws)]
    if ok.any():
        short, exact = short[ok], exact[ok]
    if reachable is not None:
        short, exact = _reachable_first(ctx, cands, ranked, short, exact, penalty, config, reachable)
    order = np.argsort(exact, kind="stable")[:config.top_k]
    best, best_score = short[order], exact[order]
    logits = -(best_score - best_score[0]) / config.temperature
    probs = torch.softmax(torch.as_tensor(logits, dtype=torch.float64), 0)
    j = int(torch.multinomial(probs, 1, generator=generator))
    c, y = divmod(int(best[j]), len(cands.yaws))
    return c, y, float(best_score[j])


def _pelvis_xy(cands: ScoredCandidates, flat_idx: np.ndarray, config: AnchorConfig) -> np.ndarray:
    c, y = np.divmod(flat_idx, len(cands.yaws))
    return transl_for(cands.template, cands.nodes[c], cands.heights[c], cands.yaws[y], config.contact_gap_m)[:, :2]


def _reachable_first(ctx: SceneContext, cands: ScoredCandidates, ranked: np.ndarray, short: np.ndarray,
                     exact: np.ndarray, penalty: np.ndarray, config: AnchorConfig,
                     reachable: Reachable) -> tuple[np.ndarray, np.ndarray]:
    """The best `config.top_k` reachable candidates of the shortlist by exact score (checked best first, `top_k` at
    a time: a check plans connectors, and the worse part of the shortlist is seldom needed), or the reachable part
    of the next windows of the ranking when the shortlist has none; NoPlacementError when no candidate at all can
    be reached."""
    by_score = np.argsort(exact, kind="stable")
    kept: list[np.ndarray] = []
    for start in range(0, len(by_score), config.top_k):
        chunk = by_score[start:start + config.top_k]
        kept.append(chunk[reachable(_pelvis_xy(cands, short[chunk], config))])
        if sum(len(k) for k in kept) >= config.top_k:
            break
    keep = np.sort(np.concatenate(kept)) if kept else np.zeros(0, np.int64)
    if len(keep):
        return short[keep], exact[keep]
    seen = set(short.tolist())
    rest = np.array([i for i in ranked if i not in seen], dtype=np.int64)
    for start in range(0, len(rest), REACH_WINDOW):
        window = rest[start:start + REACH_WINDOW]
        keep = reachable(_pelvis_xy(cands, window, config))
        if keep.any():
            window = window[keep]
            score, _ = exact_scores(ctx, cands, window, config)
            return window, score + penalty[window // len(cands.yaws)]
    raise NoPlacementError(cands.template.action, ctx.name,
                           "no reachable place: every candidate is out of reach of the walkable floor (no walkable "
                           "cell nearby from which a body can get there past walls and furniture)")
