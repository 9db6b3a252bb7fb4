"""Stage 3 of the pipeline, motion completion (paper §3.4): local piece frames, scene context, the Path
Refiner + Motion Synthesizer Transformer CVAEs, their training clips, training and checkpoint."""

from scenemotion.completion.checkpoints import load_completion, save_completion
from scenemotion.completion.context import SceneSurface, scene_points
from scenemotion.completion.frames import (
    LocalFrame,
    local_frame,
    orient_to_local,
    orient_to_world,
    points_to_local,
    points_to_world,
    resample_planned,
    stack_frames,
    straight_planned,
    yaw_to_local,
    yaw_to_world,
)
from scenemotion.completion.model import CompletionCondition, CompletionOutput, CompletionTarget, MotionCompletion

__all__ = [
    "LocalFrame", "local_frame", "stack_frames", "points_to_local", "points_to_world", "yaw_to_local", "yaw_to_world",
    "orient_to_local", "orient_to_world", "straight_planned", "resample_planned", "SceneSurface", "scene_points",
    "CompletionCondition", "CompletionTarget", "CompletionOutput", "MotionCompletion", "load_completion",
    "save_completion",
]
