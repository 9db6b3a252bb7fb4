"""Table 1 on one room: anchor diversity (K-means entropy and cluster distance over (θ, t, φ) and (t, φ)) for
Baseline (POSA-like placement), + S (same-action penalty) and + S + R (Place Refiner), each without / with the
L-BFGS anchor optimisation; with non-collision, contact and the semantic correctness of sit / lie anchors.

Per action one sequence of `anchors_per_action` anchors of that action (S acts within it); every variant
places the same poses with the same selection seed, so the variants differ only in S and R.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from shapely.geometry import Point

from scenemotion.anchors.actions import ALLOWED_LABELS, CONTACT_PART
from scenemotion.anchors.checkpoints import AnchorModels
from scenemotion.anchors.optimize import optimize_anchors
from scenemotion.anchors.placement import (
    PoseTemplate,
    SceneContext,
    ScoredCandidates,
    score_candidates,
    select_candidate,
    transl_for,
)
from scenemotion.anchors.sample import make_templates, refiner_inputs
from scenemotion.body.pose_code import rotmat_to_6d, rotmat_to_yaw, sixd_to_rotmat, with_heading
from scenemotion.config import AnchorConfig
from scenemotion.errors import NoPlacementError
from scenemotion.evaluation.rooms import LoadedRoom
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.ids import derive_seed
from scenemotion.io.layout import FurnitureLayout
from scenemotion.metrics import (
    anchor_features,
    body_sdf_values,
    cluster_entropy,
    contact_per_frame,
    kmeans,
    mean_distance_to_centre,
    non_collision_per_frame,
    placement_features,
)
from scenemotion.metrics.physical import CONTACT_THRESHOLD_M

#: (label, same-action penalty S, Place Refiner R), the paper's rows
VARIANTS: tuple[tuple[str, bool, bool], ...] = (("Baseline", False, False), ("Baseline + S", True, False),
                                                ("Baseline + S + R", True, True))
#: the semantic check per action: the pelvis is over the footprint of furniture with one of these labels
SEMANTIC = {"sit": "sit_over_seat", "lie": "lie_over_bed"}
RATES = ("non_collision", "contact", "contact_2cm", "sit_over_seat", "lie_over_bed")
DIVERSITY = ("anchor_entropy", "anchor_cluster", "position_entropy", "position_cluster")


def cell_key(variant: str, optimised: bool) -> str:
    return f"{variant}|{'w' if optimised else 'wo'}"


def place_variant(ctx: SceneContext, models: AnchorModels, x: torch.Tensor, z: torch.Tensor,
                  templates: Sequence[PoseTemplate], cands: Sequence[ScoredCandidates], action: str, use_s: bool,
                  use_r: bool, config: AnchorConfig, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Initial anchors (pose (N, D), orient (N, 6), transl (N, 3)) of one sequence for one variant."""
    gen = torch.Generator().manual_seed(seed)
    D = models.pose.pose_dim
    n = len(templates)
    nodes, heights, yaw = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    placed: list[np.ndarray] = []
    for b in range(n):
        c, y, _ = select_candidate(ctx, cands[b], np.array(placed).reshape(-1, 2), config, gen, use_penalty=use_s)
        nodes[b], heights[b], yaw[b] = cands[b].nodes[c], cands[b].heights[c], cands[b].yaws[y]
        placed.append(nodes[b])
    cxy, fyaw, fh = nodes.copy(), yaw.copy(), heights.copy()
    if use_r:
        bps, anchor = refiner_inputs(ctx, x, yaw, nodes, heights, [action] * n, models.refiner.actions)
        with torch.no_grad():
            delta = models.refiner.decode(z, bps, anchor).numpy().astype(np.float64)
        h, ok = ctx.support_height(action, nodes + delta[:, :2], config)
        cxy = np.where(ok[:, None], nodes + delta[:, :2], nodes)
        fyaw = np.where(ok, yaw + delta[:, 2], yaw)
        fh = np.where(ok, h, heights)
    transl = np.stack([transl_for(templates[b], cxy[b], np.asarray(fh[b]), np.asarray(fyaw[b]), config.contact_gap_m)
                       for b in range(n)])
    canonical = rotmat_to_6d(sixd_to_rotmat(x[:, D:]))
    orient = with_heading(canonical, torch.as_tensor(fyaw, dtype=canonical.dtype))
    return x[:, :D].clone(), orient, torch.as_tensor(transl, dtype=torch.float32)


def over_furniture(furniture: FurnitureLayout, action: str, pelvis_xy: np.ndarray) -> np.ndarray:
    """(N,) 1.0 where the pelvis is over the footprint of furniture `action` may use (a seat for sit)."""
    polys = [it.footprint_polygon() for it in furniture.items if it.label in ALLOWED_LABELS[action]]
    return np.array([any(p.contains(Point(*xy)) for p in polys) for xy in pelvis_xy], dtype=float)


def _empty_cell() -> dict[str, Any]:
    return {**{k: [] for k in DIVERSITY}, "cluster_sizes": [], **{k: [0.0, 0] for k in RATES}}


def _add_rate(cell: dict[str, Any], key: str, values: np.ndarray) -> None:
    cell[key][0] += float(np.sum(values))
    cell[key][1] += int(len(values))


def anchor_table_room(room: LoadedRoom, settings: EvalSettings) -> dict[str, Any]:
    """Table 1 sums of one room: `cells[variant|wo|w]` with per-action diversity values (averaged over
    (room, action) when pooled) and [sum, count] of the per-anchor rates; `actions` says which actions ran."""
    models, body, ctx = room.models.anchors, room.models.body, room.context
    config = settings.pipeline.anchors
    cells = {cell_key(v, o): _empty_cell() for v, _, _ in VARIANTS for o in (False, True)}
    actions: dict[str, str] = {}
    D = models.pose.pose_dim
    n = settings.anchors_per_action
    for action in settings.anchor_actions:
        gen = torch.Generator().manual_seed(derive_seed("table1/poses", settings.seed, room.spec.room_id, action))
        x, z = models.pose.sample([action] * n, generator=gen)
        templates = make_templates(body, x[:, :D], rotmat_to_6d(sixd_to_rotmat(x[:, D:])), [action] * n)
        try:
            cands = [score_candidates(ctx, t, config) for t in templates]
        except NoPlacementError as exc:
            actions[action] = f"skipped: {exc}"
            continue
        actions[action] = "ok"
        mask = torch.zeros(n, body.num_vertices, dtype=torch.bool)
        mask[:, body.parts[CONTACT_PART[action]]] = True
        place_seed = derive_seed("table1/place", settings.seed, room.spec.room_id, action)
        for name, use_s, use_r in VARIANTS:
            initial = place_variant(ctx, models, x, z, templates, cands, action, use_s, use_r, config, place_seed)
            optimised = optimize_anchors(body, ctx.sdf_lookup, *initial, mask, config)
            for opt, (p, o, t) in ((False, initial), (True, (optimised.pose, optimised.global_orient,
                                                            optimised.transl))):
                _measure(cells[cell_key(name, opt)], room, settings, action, p, o, t)
    return {"room_id": room.spec.room_id, "actions": actions, "cells": cells}


def _measure(cell: dict[str, Any], room: LoadedRoom, settings: EvalSettings, action: str, pose: torch.Tensor,
             orient: torch.Tensor, transl: torch.Tensor) -> None:
    """Add one anchor set's diversity, plausibility and semantic correctness to a Table 1 cell."""
    yaw = rotmat_to_yaw(sixd_to_rotmat(orient)).numpy()
    t = transl.numpy()
    for prefix, feats in (("anchor", anchor_features(pose.numpy(), t, yaw)), ("position", placement_features(t, yaw))):
        centres, labels = kmeans(feats, settings.kmeans_k, settings.seed, n_init=settings.kmeans_restarts)
        cell[f"{prefix}_entropy"].append(cluster_entropy(labels))
        cell[f"{prefix}_cluster"].append(mean_distance_to_centre(feats, centres, labels))
        if prefix == "anchor":  # the histogram of the report: cluster sizes, largest first
            cell["cluster_sizes"].append(sorted(np.bincount(labels).tolist(), reverse=True))
    sdf = body_sdf_values(room.models.body, room.sdf, pose, orient, transl)
    _add_rate(cell, "non_collision", non_collision_per_frame(sdf))
    _add_rate(cell, "contact", contact_per_frame(sdf))
    _add_rate(cell, "contact_2cm", contact_per_frame(sdf, CONTACT_THRESHOLD_M))
    if action in SEMANTIC and room.furniture is not None:
        _add_rate(cell, SEMANTIC[action], over_furniture(room.furniture, action, t[:, :2]))


def pool(parts: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Table 1 over rooms: diversity averaged over (room, action), rates pooled over anchors; None when empty."""
    parts = [p for p in parts if p]
    if not parts:
        return None
    rows = []
    for name, _, _ in VARIANTS:
        for opt in (False, True):
            cells = [p["cells"][cell_key(name, opt)] for p in parts]
            row: dict[str, Any] = {"method": name, "optimised": opt}
            for key in DIVERSITY:
                values = [v for c in cells for v in c[key]]
                row[key] = float(np.mean(values)) if values else None
            for key in RATES:
                s, c = sum(cell[key][0] for cell in cells), sum(cell[key][1] for cell in cells)
                row[key] = s / c if c else None
            row["anchor_sets"] = sum(len(c["anchor_entropy"]) for c in cells)
            row["mean_cluster_sizes"] = _mean_sizes([s for c in cells for s in c["cluster_sizes"]])
            rows.append(row)
    return {"rows": rows, "actions": {p["room_id"]: p["actions"] for p in parts}}


def _mean_sizes(sizes: list[list[int]]) -> list[float]:
    """Mean of the largest-first cluster-size lists, as shares of each set (sets may have fewer clusters)."""
    if not sizes:
        return []
    width = max(len(s) for s in sizes)
    shares = np.zeros((len(sizes), width))
    for i, s in enumerate(sizes):
        shares[i, :len(s)] = np.asarray(s) / max(sum(s), 1)
    return shares.mean(0).tolist()
