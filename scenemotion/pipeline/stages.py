"""The stages of one populate sample as plain functions (anchors → paths → completion → optimisation → body).

`populate` calls them in order; the Prefect tasks of `tasks/` wrap the same functions. Each takes the
preprocessed scene, its config and the loaded models, and returns data (no files).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from scenemotion.anchors.sample import Anchors, sample_anchors
from scenemotion.body.base import BodyModel
from scenemotion.completion.context import SceneSurface
from scenemotion.completion.inference import CompletedMotion, anchor_states, complete_sequence
from scenemotion.config import PopulateConfig
from scenemotion.digest import sha256_json
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.optimize import optimize_motion
from scenemotion.pipeline.models import PipelineModels
from scenemotion.planning.plan import PlannedPath, Planner


def derive_seed(*parts: object) -> int:
    """A seed in [0, 2³¹) from any JSON-able parts: sample k of seed s, path i of a sample, …"""
    return int(sha256_json(list(parts))[:8], 16) % (2 ** 31)


def run_anchors(scene: PreprocessedScene, actions: Sequence[str], seed: int, config: PopulateConfig,
                models: PipelineModels, scene_name: str) -> Anchors:
    """One sample of anchors for `actions` (stage 1)."""
    return sample_anchors(scene, actions, 1, seed, config.anchors, models=models.anchors, body=models.body,
                          scene_name=scene_name)


def run_planning(planner: Planner, anchors: Anchors, seed: int, config: PopulateConfig) -> list[PlannedPath]:
    """One path from each anchor to the next (stage 2); path i uses seed derive_seed(seed, "path", i)."""
    paths = []
    for i in range(len(anchors.actions) - 1):
        a, b = anchors.transl[0, i], anchors.transl[0, i + 1]
        paths.append(planner.plan(a[:2], b[:2], 1, derive_seed(seed, "path", i), config.plan_method,
                                  start_yaw=float(anchors.yaw[0, i]), goal_yaw=float(anchors.yaw[0, i + 1]))[0])
    return paths


def run_completion(scene: PreprocessedScene, anchors: Anchors, paths: Sequence[PlannedPath], seed: int,
                   config: PopulateConfig, models: PipelineModels, surface: SceneSurface | None = None) -> CompletedMotion:
    """The motion through the anchors along the paths (stage 3)."""
    states = anchor_states(anchors.actions, anchors.pose[0], anchors.global_orient[0], anchors.transl[0])
    return complete_sequence(scene, states, paths, models.completion, models.anchors.pose, models.body,
                             config.completion, seed, config.completion_method, surface)


@dataclass(frozen=True)
class FinalMotion:
    """The motion after (optional) optimisation; arrays (T, ...)."""

    transl: np.ndarray  #: (T, 3)
    global_orient: np.ndarray  #: (T, 6)
    pose: np.ndarray  #: (T, D)
    losses_before: dict[str, float]
    losses_after: dict[str, float]


def run_optimisation(scene: PreprocessedScene, motion: CompletedMotion, config: PopulateConfig, models: PipelineModels,
                     sdf: TorchSDF | None = None) -> FinalMotion:
    """Adam on the whole sequence (feet, penetration, smoothness, fidelity, anchors); identity when disabled."""
    if not config.optimize or config.optim.iterations == 0:
        return FinalMotion(motion.transl, motion.global_orient, motion.pose, {}, {})
    res = optimize_motion(models.body, sdf if sdf is not None else TorchSDF(scene.sdf), scene.floor, motion.pose,
                          motion.global_orient, motion.transl, motion.anchor_frames, config.optim, motion.fps)
    as_np = lambda x: x.detach().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)  # noqa: E731
    return FinalMotion(as_np(res.transl).astype(np.float32), as_np(res.global_orient).astype(np.float32),
                       as_np(res.pose).astype(np.float32), dict(res.losses_before), dict(res.losses_after))


def posed_body(body: BodyModel, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray,
               batch: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """(joints (T, J, 3), vertices (T, V, 3)) of a motion, float32, in batches of `batch` frames."""
    joints, verts = [], []
    with torch.no_grad():
        for s in range(0, len(pose), batch):
            out = body(torch.as_tensor(pose[s:s + batch], dtype=torch.float32),
                       torch.as_tensor(global_orient[s:s + batch], dtype=torch.float32),
                       torch.as_tensor(transl[s:s + batch], dtype=torch.float32))
            joints.append(out.joints.numpy()), verts.append(out.vertices.numpy())
    return np.concatenate(joints).astype(np.float32), np.concatenate(verts).astype(np.float32)
