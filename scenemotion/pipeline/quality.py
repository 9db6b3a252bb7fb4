"""Per-sample quality numbers written to report.json (physical plausibility, foot skating, continuity,
anchors), and `finish_sample`: the posed body and those numbers of a sample whose stages have run."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from scenemotion.anchors.actions import ALLOWED_LABELS
from scenemotion.anchors.placement import SceneContext
from scenemotion.anchors.sample import Anchors
from scenemotion.body.base import BodyModel, carrier_mask, posed_body
from scenemotion.body.parts import limb_vertices
from scenemotion.completion.inference import CompletedMotion
from scenemotion.config import PopulateConfig
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.metrics.gait import leg_length_m, motion_gait_stats, steady_walking, summarize_gait
from scenemotion.metrics.motion import feet_from_vertices, foot_skating, max_frame_jump_m
from scenemotion.metrics.physical import (
    contact,
    deep_penetration,
    non_collision,
    non_collision_per_frame,
    outside_room,
    outside_room_per_frame,
)
from scenemotion.metrics.support import (
    BELOW_PROBE_M,
    FLOATING_M,
    floating_frames,
    held_from_below,
    largest_vertex_move_m,
    limb_support,
    unsupported_frames,
)
from scenemotion.optimize.motion import FinalMotion, detect_stance, foot_skate_m
from scenemotion.optimize.retime import map_frames, nearest_frames, resample
from scenemotion.pipeline.models import PipelineModels
from scenemotion.pipeline.results import SampleResult
from scenemotion.planning.plan import PlannedPath


def sdf_of_vertices(scene: PreprocessedScene, vertices: np.ndarray, stride: int = 1) -> np.ndarray:
    """Scene SDF (T, V') at every `stride`-th body vertex of each frame (T, V, 3)."""
    v = vertices[:, ::stride]
    return scene.sdf.query(v.reshape(-1, 3)).reshape(v.shape[:2])


def held_vertices(scene: PreprocessedScene, vertices: np.ndarray, sdf: np.ndarray) -> np.ndarray:
    """(T, V) bool: vertices `(T, V, 3)` held from below (`metrics.support.held_from_below`); the SDF over a
    vertex is read only where the vertex is near enough to a surface to be held (`sdf (T, V)` at them)."""
    held = np.zeros(sdf.shape, bool)
    near = sdf <= FLOATING_M
    if near.any():
        above = vertices[near] + np.array([0.0, 0.0, BELOW_PROBE_M])
        held[near] = held_from_below(sdf[near], scene.sdf.query(above))
    return held


def frame_measures(scene: PreprocessedScene, vertices: np.ndarray, sdf: np.ndarray | None = None,
                   regions: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per frame of a motion (vertices (T, V, 3)): `non_collision` (share of vertices in the room's free
    space), `penetration_m` (deepest vertex inside furniture, walls or the outside), `outside_room` (a vertex
    behind a wall, under the floor or beyond the scanned area) — the frame table's quality columns.
    `sdf`, `regions` (T, V): the vertices' SDF and regions when the caller has them already."""
    sdf = sdf_of_vertices(scene, vertices) if sdf is None else sdf
    regions = scene.sdf.region_at(vertices) if regions is None else regions
    return {"non_collision": non_collision_per_frame(sdf).astype(np.float32),
            "penetration_m": np.clip(-sdf, 0, None).max(axis=1).astype(np.float32),
            "outside_room": outside_room_per_frame(regions, sdf).astype(bool)}


def motion_quality(scene: PreprocessedScene, body: BodyModel, transl: np.ndarray, global_orient: np.ndarray,
                   pose: np.ndarray, vertices: np.ndarray, anchor_frames: np.ndarray, anchor_transl: np.ndarray,
                   fps: float, stance: np.ndarray | None = None, sdf: np.ndarray | None = None,
                   regions: np.ndarray | None = None) -> dict[str, Any]:
    """Non-collision and contact (docs/design.md, "Metrics") against the room's free space, penetration depth,
    the share of frames reaching outside the room (`outside_room`) or 5 cm deep into the scene
    (`deep_penetration`), foot skating, the largest pelvis jump between frames, and how far the pelvis is
    from each anchor at its frame.

    `foot_skate_mps`: mean sliding speed of the stance feet (`stance (T, 2)`, by default detected on this
    motion; pass the stance of the motion before optimisation to compare the same feet before and after);
    `foot_slide_low_mps`: speed of any foot within 5 cm of the floor (height-only, counts low swings too).
    `sdf`, `regions` (T, V): the vertices' SDF and regions when the caller has them already."""
    sdf = sdf_of_vertices(scene, vertices) if sdf is None else sdf
    regions = scene.sdf.region_at(vertices) if regions is None else regions
    anchor_err = np.linalg.norm(transl[anchor_frames] - anchor_transl, axis=1) if len(anchor_frames) else np.zeros(0)
    parts = {k: v.numpy() for k, v in body.parts.items()}
    slide = foot_skating(feet_from_vertices(vertices, parts), fps, floor_z=float(scene.floor.floor_z))
    skate = foot_skate_m(body, scene.floor, pose, global_orient, transl, fps, stance=stance)
    return {
        "non_collision": round(float(non_collision(sdf)), 5),
        "contact": round(float(contact(sdf)), 5),
        "contact_2cm": round(float(contact(sdf, threshold=0.02)), 5),
        "floating_frames": round(floating_frames(sdf), 5),
        "unsupported_frames": round(unsupported_frames(held_vertices(scene, vertices, sdf),
                                                       carrier_mask(body).numpy()), 5),
        "max_vertex_move_m": round(largest_vertex_move_m(vertices), 5),
        "penetration_mean_m": round(float(np.clip(-sdf, 0, None).mean()), 6),
        "penetration_max_m": round(float(np.clip(-sdf, 0, None).max()), 5),
        "deep_penetration": round(deep_penetration(sdf), 5),
        "outside_room": round(outside_room(regions, sdf), 5),
        "foot_skate_mps": round(float(skate), 5),
        "foot_slide_low_mps": round(float(slide), 5),
        "max_frame_jump_m": round(float(max_frame_jump_m(transl)), 5),
        "anchor_error_max_m": round(float(anchor_err.max()) if len(anchor_err) else 0.0, 6),
    }


#: the gait statistics a report keeps per sample (`metrics.gait`, over its steady walking)
REPORT_GAIT = ("seconds", "speed_mps", "cadence_spm", "step_length_legs", "stance_ratio", "mid_stance_speed_mps",
               "swing_height_m", "alternation", "stride_time_cv", "pelvis_bob_m")


def walking_gait(pre: PreprocessedScene, body: BodyModel, joints: np.ndarray, frame_actions: np.ndarray,
                 fps: float) -> dict[str, float | None]:
    """The gait statistics (`REPORT_GAIT`, medians over walking runs; None where a run is too short to tell)
    of the steady walking of a motion (`metrics.gait.steady_walking`)."""
    floor_z = float(pre.floor.floor_z)
    rest = body.rest_joints.detach().cpu().numpy()
    names = body.joint_names
    if body.name == "smplx":  # the gait measures name Anny's joints: the SMPL-X joints at the same places
        from scenemotion.body.smplx_retarget import ANNY_NAME_OF_SMPLX

        names = tuple(ANNY_NAME_OF_SMPLX.get(n, n) for n in names)
    labels = steady_walking(joints, frame_actions, names, fps, floor_z, float(body.rest_transl[2]))
    summary = summarize_gait(motion_gait_stats(joints, labels, names, fps, floor_z, leg_length_m(names, rest)))
    return {k: (round(float(summary[k]), 5) if np.isfinite(summary[k]) else None) for k in REPORT_GAIT}


def resting_ends(body: BodyModel, action: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The limb ends that rest on something in a pose of `action` (`metrics.support.limb_support`), each with
    the body vertices it may rest on instead of the scene."""
    limbs = limb_vertices(body.skin_weights.detach().cpu().numpy(), body.joint_names, body.parents, body.part_bones)
    everything = np.arange(body.num_vertices)
    none = np.zeros(0, np.int64)
    feet = {"left_foot": (limbs["left_foot"], limbs["right_leg"]), "right_foot": (limbs["right_foot"], limbs["left_leg"])}
    if action == "lie":
        trunk = np.union1d(body.parts["back"].cpu().numpy(), body.parts["buttocks"].cpu().numpy())
        return {**feet, "left_hand": (limbs["left_hand"], np.setdiff1d(everything, limbs["left_arm"])),
                "right_hand": (limbs["right_hand"], np.setdiff1d(everything, limbs["right_arm"])),
                "head": (limbs["head"], np.union1d(limbs["left_arm"], limbs["right_arm"])), "trunk": (trunk, none)}
    if action == "sit":
        return {**feet, "buttocks": (body.parts["buttocks"].cpu().numpy(), none)}
    return {"left_foot": (limbs["left_foot"], none), "right_foot": (limbs["right_foot"], none)}


def anchor_measures(pre: PreprocessedScene, body: BodyModel, anchors: Anchors, vertices: np.ndarray,
                    anchor_frames: np.ndarray) -> list[dict[str, Any]]:
    """Per interaction anchor of a sample: its action, the support of the body at its frame
    (`metrics.support.limb_support`) and, when the scene has semantics, the label of the surface under
    its contact point and whether the action may rest on it (`anchors.actions.ALLOWED_LABELS`)."""
    labels = SceneContext(pre).surface_label_map
    out = []
    for i, (action, frame) in enumerate(zip(anchors.actions, anchor_frames)):
        v = vertices[int(frame)]
        support = limb_support(v, pre.sdf.query(v), resting_ends(body, action))
        entry: dict[str, Any] = {"action": action, "frame": int(frame),
                                 **{k: (round(x, 5) if isinstance(x, float) else x) for k, x in support.items()}}
        label = None
        if labels is not None:
            ij = np.clip(pre.floor.cell_of(np.asarray(anchors.contact_xy[0, i], np.float64)), 0,
                         np.array(labels.shape) - 1)
            lid = int(labels[ij[0], ij[1]])
            label = pre.label_names.get(lid, pre.label_names.get(str(lid))) if lid >= 0 else None
        entry["support_label"] = label
        entry["semantic_ok"] = None if label is None else bool(label in ALLOWED_LABELS.get(action, ()))
        out.append(entry)
    return out


def completed_at(completed: CompletedMotion, times: np.ndarray | None) -> CompletedMotion:
    """The completed motion re-sampled at the frames `times (T',)` of a retimed final motion
    (`FinalMotion.times`), so that before and after optimisation share frames, labels and anchor frames;
    `completed` itself when `times` is None."""
    if times is None:
        return completed
    nearest = nearest_frames(times, completed.n_frames)
    return dataclasses.replace(
        completed, transl=resample(completed.transl, times), global_orient=resample(completed.global_orient, times, True),
        pose=resample(completed.pose, times, True), frame_actions=completed.frame_actions[nearest],
        anchor_frames=map_frames(completed.anchor_frames, times), seam_frames=map_frames(completed.seam_frames, times))


def finish_sample(pre: PreprocessedScene, k: int, seed: int, anchors: Anchors, paths: list[PlannedPath],
                  completed: CompletedMotion, final: FinalMotion, config: PopulateConfig, models: PipelineModels,
                  stage_s: dict[str, float]) -> SampleResult:
    """The posed body and quality metrics of sample `k` whose stages have run; `stage_s` holds their timings.

    The stance feet are detected once, on the completed motion, so before and after optimisation are
    measured on the same feet; a retimed final motion has the completed one re-sampled at its frames
    (`completed_at`), which the result keeps."""
    t0 = time.perf_counter()
    completed = completed_at(completed, final.times)
    joints, vertices = posed_body(models.body, final.pose, final.global_orient, final.transl)
    t1 = time.perf_counter()
    stance = detect_stance(models.body, pre.floor, completed.pose, completed.global_orient, completed.transl,
                           completed.fps, config.optim).numpy()
    sdf, regions = sdf_of_vertices(pre, vertices), pre.sdf.region_at(vertices)  # read by both measures below
    metrics = motion_quality(pre, models.body, final.transl, final.global_orient, final.pose, vertices,
                             completed.anchor_frames, anchors.transl[0], completed.fps, stance, sdf, regions)
    if config.optimize and final.losses_before:
        joints0, vertices0 = posed_body(models.body, completed.pose, completed.global_orient, completed.transl)
        before = motion_quality(pre, models.body, completed.transl, completed.global_orient, completed.pose,
                                vertices0, completed.anchor_frames, anchors.transl[0], completed.fps, stance)
        before["stance_skate_mps"] = walking_gait(pre, models.body, joints0, completed.frame_actions,
                                                  completed.fps)["mid_stance_speed_mps"]
        metrics["before_optimisation"] = before
    metrics.update(frames=completed.n_frames, duration_s=round(completed.n_frames / completed.fps, 3),
                   pieces=completed.pieces, path_length_m=round(float(sum(p.length_m for p in paths)), 4))
    metrics["gait"] = walking_gait(pre, models.body, joints, completed.frame_actions, completed.fps)
    metrics["stance_skate_mps"] = metrics["gait"]["mid_stance_speed_mps"]
    metrics["anchors"] = anchor_measures(pre, models.body, anchors, vertices, completed.anchor_frames)
    per_frame = frame_measures(pre, vertices, sdf, regions)
    timings = {**stage_s, "body": round(t1 - t0, 4), "metrics": round(time.perf_counter() - t1, 4)}
    return SampleResult(index=k, seed=seed, anchors=anchors, paths=paths, completed=completed, final=final,
                        joints=joints, vertices=vertices, metrics=metrics, timings_s=timings, frames=per_frame)
