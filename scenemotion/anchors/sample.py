"""`sample_anchors`: stage 1 end to end — pose CVAE → placement (S) → Place Refiner (R) → L-BFGS.

An anchor is a body in the scene (pose code, 6D root orientation, pelvis position, joints) with an
action label. For `actions = (a_1 … a_N)` and `n_samples = K` the result holds K independent
samples of N anchors each; the same-action penalty S acts within one sample (a sequence "sit, sit,
sit" spreads over different seats).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from scenemotion.anchors.actions import CONTACT_PART, check_actions, one_hot
from scenemotion.anchors.checkpoints import AnchorModels, load_models
from scenemotion.anchors.optimize import optimize_anchors
from scenemotion.anchors.placement import (
    PoseTemplate,
    Reachable,
    SceneContext,
    score_candidates,
    select_candidate,
    transl_for,
)
from scenemotion.body import load_body
from scenemotion.body.base import BodyModel
from scenemotion.body.parts import arm_vertices
from scenemotion.body.pose_code import rotmat_to_6d, rotmat_to_yaw, sixd_to_rotmat, with_heading
from scenemotion.config import DEFAULT_ANCHORS, AnchorConfig
from scenemotion.errors import ConfigError
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.atomic import atomic_path, write_json_atomic

FORMAT = "scenemotion.anchors/1"


@dataclass(frozen=True)
class Anchors:
    """K samples of N anchors: arrays shaped (K, N, ...); world frame, z up, metres."""

    actions: tuple[str, ...]  #: (N,)
    pose: np.ndarray  #: (K, N, D) pose code
    global_orient: np.ndarray  #: (K, N, 6) 6D root orientation
    transl: np.ndarray  #: (K, N, 3) pelvis position
    joints: np.ndarray  #: (K, N, J, 3) world joint positions
    yaw: np.ndarray  #: (K, N) heading (radians, `pose_code.rotmat_to_yaw`)
    contact_xy: np.ndarray  #: (K, N, 2) where the contact part's centroid was placed (after R)
    score: np.ndarray  #: (K, N) placement score of the chosen candidate (lower is better)
    seed: int
    meta: dict[str, Any] = field(default_factory=dict)  #: config digest, checkpoint digests, timings

    @property
    def n_samples(self) -> int:
        return int(self.pose.shape[0])

    def save(self, out_dir: str | Path, name: str = "anchors") -> tuple[Path, Path]:
        """Write `<out_dir>/<name>.npz` (arrays) and `<name>.json` (actions, seed, meta) atomically."""
        out_dir = Path(out_dir)
        npz = out_dir / f"{name}.npz"
        with atomic_path(npz) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, actions=np.array(self.actions), pose=self.pose, global_orient=self.global_orient,
                         transl=self.transl, joints=self.joints, yaw=self.yaw, contact_xy=self.contact_xy,
                         score=self.score, seed=np.int64(self.seed))
        js = out_dir / f"{name}.json"
        anchors = [[{"action": a, "transl": self.transl[k, i].round(4).tolist(),
                     "yaw_rad": round(float(self.yaw[k, i]), 4), "score": round(float(self.score[k, i]), 5)}
                    for i, a in enumerate(self.actions)]
                   for k in range(self.n_samples)]
        write_json_atomic(js, {"format": FORMAT, "actions": list(self.actions), "seed": self.seed,
                               "samples": anchors, **self.meta})
        return npz, js


def make_templates(body: BodyModel, pose: torch.Tensor, canonical: torch.Tensor,
                   actions: Sequence[str]) -> list[PoseTemplate]:
    """Canonical-frame vertices of each pose (pelvis at the origin, heading 0)."""
    parts = {k: v.numpy() for k, v in body.parts.items()}
    with torch.no_grad():
        v = body(pose, canonical, torch.zeros(len(pose), 3, dtype=pose.dtype)).vertices.numpy().astype(np.float64)
    return [PoseTemplate(v[i], parts[CONTACT_PART[a]], a) for i, a in enumerate(actions)]


def refiner_inputs(ctx: SceneContext, x: torch.Tensor, yaw: np.ndarray, nodes: np.ndarray, heights: np.ndarray,
                   actions: Sequence[str], known: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """(BPS features (B, n_basis), initial-anchor vectors (B, ·)) of the Place Refiner."""
    feats, centers = ctx.bps_feature(nodes)
    anchor = torch.cat([x.to(torch.float32),
                        torch.as_tensor(np.stack([np.cos(yaw), np.sin(yaw)], 1), dtype=torch.float32),
                        torch.as_tensor(nodes - centers[:, :2], dtype=torch.float32),
                        torch.as_tensor(heights - ctx.scene.floor.floor_z, dtype=torch.float32)[:, None],
                        one_hot(list(actions), known)], 1)
    return torch.as_tensor(feats, dtype=torch.float32), anchor


def resting_vertices(body: BodyModel, action: str) -> np.ndarray:
    """The vertices of a body doing `action` that rest on something: lying, all of them (the arms on the bed
    or on the body, `anchors.optimize.resting_distance`); otherwise the soles (a seated body's buttocks are
    its contact part already)."""
    if action == "lie":
        return np.arange(body.num_vertices)
    return body.parts["soles"].cpu().numpy()


def body_arms(body: BodyModel) -> torch.Tensor:
    """The arm vertex ids of `body` (`body.parts.arm_vertices`)."""
    return torch.as_tensor(arm_vertices(body.skin_weights.detach().cpu().numpy(), body.joint_names, body.parents,
                                        body.part_bones))


def sample_anchors(scene: PreprocessedScene, actions: Sequence[str], n_samples: int = 1, seed: int = 0,
                   config: AnchorConfig = DEFAULT_ANCHORS, *, models: AnchorModels | None = None,
                   body: BodyModel | None = None, scene_name: str = "<scene>", reachable: Reachable | None = None,
                   targets: Sequence[np.ndarray | None] | None = None) -> Anchors:
    """K = `n_samples` samples of anchors for `actions` in `scene`; the same inputs and seed give the same anchors.

    `reachable(pelvis_xy (P, 2)) -> (P,) bool`: only candidates a body can get to count (e.g. an approach
    in the walkable region the sequence uses, `planning.approach.Approaches`). `targets`: per action an
    (nx, ny) mask of the furniture it must use (`anchors.targets`), or None. Raises UnknownActionError
    for an action the pose CVAE does not know and NoPlacementError when the scene has no valid (reachable)
    place for one of the actions.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if models is None:
        models = load_models(config.checkpoint_dir, refiner=config.refiner)
    actions = check_actions(actions, models.pose.actions)
    if n_samples < 1 or not actions:
        raise ConfigError(f"anchors: n_samples={n_samples} and {len(actions)} actions; need n_samples >= 1 "
                          "and at least one action")
    body = body if body is not None else load_body("anny", "lowres")
    ctx = SceneContext(scene, scene_name)
    gen = torch.Generator().manual_seed(int(seed))
    flat = [a for _ in range(n_samples) for a in actions]
    B, D = len(flat), models.pose.pose_dim

    # 1. scene-agnostic poses
    x, z = models.pose.sample(flat, generator=gen)
    pose, canonical = x[:, :D], x[:, D:]
    canonical = rotmat_to_6d(sixd_to_rotmat(canonical))  # re-orthonormalise the decoded 6D
    templates = make_templates(body, pose, canonical, flat)
    timings["pose_s"] = time.perf_counter() - t0

    # 2. placement with the same-action penalty, sequentially within each sample
    t1 = time.perf_counter()
    nodes = np.zeros((B, 2))
    heights = np.zeros(B)
    yaw = np.zeros(B)
    score = np.zeros(B)
    for k in range(n_samples):
        placed: dict[str, list[np.ndarray]] = {}
        for i, a in enumerate(actions):
            b = k * len(actions) + i
            cands = score_candidates(ctx, templates[b], config, targets[i] if targets is not None else None)
            c, y, score[b] = select_candidate(ctx, cands, np.array(placed.get(a, [])).reshape(-1, 2), config, gen,
                                              reachable=reachable)
            nodes[b], heights[b], yaw[b] = cands.nodes[c], cands.heights[c], cands.yaws[y]
            placed.setdefault(a, []).append(nodes[b])
    timings["place_s"] = time.perf_counter() - t1

    # 3. Place Refiner offsets (Δx, Δy, Δyaw); the height follows the support under the new point
    t2 = time.perf_counter()
    contact_xy, final_yaw, final_h = nodes.copy(), yaw.copy(), heights.copy()
    if config.refiner and models.refiner is not None:
        bps, anchor = refiner_inputs(ctx, x, yaw, nodes, heights, flat, models.refiner.actions)
        with torch.no_grad():
            delta = models.refiner.decode(z, bps, anchor).numpy().astype(np.float64)
        contact_xy = nodes + delta[:, :2]
        final_yaw = yaw + delta[:, 2]
        for b, a in enumerate(flat):
            h, ok = ctx.support_height(a, contact_xy[b:b + 1], config)
            if ok[0]:
                final_h[b] = h[0]
            else:  # the offset left the support surface: keep the candidate
                contact_xy[b], final_yaw[b] = nodes[b], yaw[b]
    transl = np.stack([transl_for(templates[b], contact_xy[b], np.asarray(final_h[b]), np.asarray(final_yaw[b]),
                                  config.contact_gap_m) for b in range(B)])
    orient = with_heading(canonical, torch.as_tensor(final_yaw, dtype=canonical.dtype))
    timings["refine_s"] = time.perf_counter() - t2

    # 4. L-BFGS anchor optimisation, batched over all anchors
    t3 = time.perf_counter()
    transl_t = torch.as_tensor(transl, dtype=torch.float32)
    opt_meta: dict[str, float] = {}
    if config.optimize:
        mask = torch.zeros(B, body.num_vertices, dtype=torch.bool)
        for b, tpl in enumerate(templates):
            mask[b, torch.as_tensor(tpl.contact)] = True
        support = torch.zeros(B, body.num_vertices, dtype=torch.bool)
        for b, a in enumerate(flat):
            support[b, torch.as_tensor(resting_vertices(body, a))] = True
        res = optimize_anchors(body, ctx.sdf_lookup, pose, orient, transl_t, mask, config, support, body_arms(body))
        pose, orient, transl_t = res.pose, res.global_orient, res.transl
        opt_meta = {"loss_before": res.loss_before, "loss_after": res.loss_after}
    timings["optimize_s"] = time.perf_counter() - t3
    with torch.no_grad():
        joints = body(pose, orient, transl_t).joints.numpy()
    final_yaw = rotmat_to_yaw(sixd_to_rotmat(orient)).numpy()
    timings["total_s"] = time.perf_counter() - t0
    shape = (n_samples, len(actions))
    meta = {"config_digest": config.digest(), "checkpoints": models.digests or {}, "timings_s": timings,
            "per_anchor_s": timings["total_s"] / B, "optimization": opt_meta}
    return Anchors(actions=actions, pose=pose.numpy().reshape(*shape, -1),
                   global_orient=orient.numpy().reshape(*shape, 6), transl=transl_t.numpy().reshape(*shape, 3),
                   joints=joints.reshape(*shape, *joints.shape[1:]), yaw=final_yaw.reshape(shape),
                   contact_xy=contact_xy.reshape(*shape, 2), score=score.reshape(shape), seed=int(seed), meta=meta)

