"""Per-sample quality numbers written to report.json: physical plausibility, foot skating, continuity, anchors."""

from __future__ import annotations

from typing import Any

import numpy as np

from scenemotion.body.base import BodyModel
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.metrics.motion import feet_from_vertices, foot_skating, max_frame_jump_m
from scenemotion.metrics.physical import contact, non_collision
from scenemotion.optimize import foot_skate_m


def sdf_of_vertices(scene: PreprocessedScene, vertices: np.ndarray, stride: int = 1) -> np.ndarray:
    """Scene SDF (T, V') at every `stride`-th body vertex of each frame (T, V, 3)."""
    v = vertices[:, ::stride]
    return scene.sdf.query(v.reshape(-1, 3)).reshape(v.shape[:2])


def motion_quality(scene: PreprocessedScene, body: BodyModel, transl: np.ndarray, global_orient: np.ndarray,
                   pose: np.ndarray, vertices: np.ndarray, anchor_frames: np.ndarray, anchor_transl: np.ndarray,
                   fps: float, stance: np.ndarray | None = None) -> dict[str, Any]:
    """Non-collision and contact (DESIGN "Metrics"), penetration depth, foot skating, the largest pelvis
    jump between frames, and how far the pelvis is from each anchor at its frame.

    `foot_skate_mps`: mean sliding speed of the stance feet (`stance (T, 2)`, by default detected on this
    motion; pass the stance of the motion before optimisation to compare the same feet before and after);
    `foot_slide_low_mps`: speed of any foot within 5 cm of the floor (height-only, counts low swings too)."""
    sdf = sdf_of_vertices(scene, vertices)
    anchor_err = np.linalg.norm(transl[anchor_frames] - anchor_transl, axis=1) if len(anchor_frames) else np.zeros(0)
    parts = {k: v.numpy() for k, v in body.parts.items()}
    slide = foot_skating(feet_from_vertices(vertices, parts), fps, floor_z=float(scene.floor.floor_z))
    skate = foot_skate_m(body, scene.floor, pose, global_orient, transl, fps, stance=stance)
    return {
        "non_collision": round(float(non_collision(sdf)), 5),
        "contact": round(float(contact(sdf)), 5),
        "contact_2cm": round(float(contact(sdf, threshold=0.02)), 5),
        "penetration_mean_m": round(float(np.clip(-sdf, 0, None).mean()), 6),
        "penetration_max_m": round(float(np.clip(-sdf, 0, None).max()), 5),
        "foot_skate_mps": round(float(skate), 5),
        "foot_slide_low_mps": round(float(slide), 5),
        "max_frame_jump_m": round(float(max_frame_jump_m(transl)), 5),
        "anchor_error_max_m": round(float(anchor_err.max()) if len(anchor_err) else 0.0, 6),
    }
