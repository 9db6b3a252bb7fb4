"""Training clips of the motion-completion networks (stage 3): M-frame windows of the corpus's continuous
sequences, each expressed in its own local frame (`scenemotion.completion.frames`).

A window starts every `stride` frames inside each run of consecutive frames of one (room_id,
sequence_id), whatever the actions (so sit → walk and walk → lie transitions are in). Its start and end
anchors are its first and last frames; the local frame has its origin at frame 0's pelvis x, y and
the room's floor z, its x axis from the first to the last pelvis xy. The planned path is the straight
line between them (supplement: "the directions pointing from the beginning to the ending point").

Action labels of the anchors (`anchor_labels`): the corpus's steady labels (stand, sit, lie, squat,
walk) are kept; a frame with a transition label `a_to_b` (or any label that is not an anchor action,
such as mocap's `unlabelled`) takes the label of the nearest steady frame of its sequence (the earlier
one on ties), so the first half of `stand_to_sit` is "stand" and the second half "sit". A sequence
with no steady frame is "stand".

Scene context: the room mesh `<corpus>/rooms/<room_id>.ply` (preprocessed through the cache) gives
the floor height and the scene points. Rows with no room mesh (mocap, source "cmu") stand on z = 0
and get the empty context (`context.empty_points`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from scenemotion.anchors.actions import ANCHOR_ACTIONS
from scenemotion.body.pose_code import split_heading
from scenemotion.completion.context import empty_points, piece_center, scene_surface
from scenemotion.completion.frames import LocalFrame, local_frame, points_to_local, straight_planned, yaw_to_local
from scenemotion.completion.model import CompletionCondition, CompletionTarget
from scenemotion.config import DEFAULT_PREPROCESS, PreprocessConfig
from scenemotion.errors import ConfigError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.corpus import Corpus


def anchor_labels(actions: np.ndarray, known: Sequence[str] = ANCHOR_ACTIONS) -> np.ndarray:
    """Per-frame anchor action (T,) of one sequence's labels (T,) in frame order (see the module docstring)."""
    actions = np.asarray(actions).astype(str)
    steady = np.flatnonzero(np.isin(actions, list(known)))
    if len(steady) == 0:
        return np.full(len(actions), "stand" if "stand" in known else known[0], dtype=object).astype(str)
    t = np.arange(len(actions))
    pos = np.clip(np.searchsorted(steady, t), 0, len(steady) - 1)
    before = steady[np.clip(pos - 1, 0, len(steady) - 1)]
    after = steady[pos]
    nearest = np.where(np.abs(t - before) <= np.abs(after - t), before, after)
    return actions[nearest]


@dataclass(frozen=True)
class ClipSet:
    """C clips of M frames in their local frames (metres, radians); anchors are frames 0 and M − 1.

    room_id, sequence_id (C,) str; start_frame (C,) index of frame 0 in its sequence; origin (C, 3) and
    heading (C,) of each local frame; start_action / end_action (C,) anchor labels; transl (C, M, 3);
    yaw (C, M); canonical_orient (C, M, 6) heading-free root orientation; pose (C, M, D);
    planned (C, M, 4) straight planned path; scene (C, N, 3) local scene points.
    """

    room_id: np.ndarray
    sequence_id: np.ndarray
    start_frame: np.ndarray
    origin: np.ndarray
    heading: np.ndarray
    start_action: np.ndarray
    end_action: np.ndarray
    transl: np.ndarray
    yaw: np.ndarray
    canonical_orient: np.ndarray
    pose: np.ndarray
    planned: np.ndarray
    scene: np.ndarray
    actions: tuple[str, ...] = ANCHOR_ACTIONS

    def __len__(self) -> int:
        return int(len(self.start_frame))

    @property
    def frames(self) -> int:
        return int(self.transl.shape[1])

    def frame(self, i: int) -> LocalFrame:
        return LocalFrame(self.origin[i].copy(), float(self.heading[i]))

    def select(self, idx: np.ndarray) -> "ClipSet":
        return ClipSet(**{f.name: getattr(self, f.name)[idx] if f.name != "actions" else self.actions
                          for f in fields(self)})

    def _one_hot(self, labels: np.ndarray) -> torch.Tensor:
        idx = torch.as_tensor([self.actions.index(str(a)) for a in labels], dtype=torch.long)
        return torch.nn.functional.one_hot(idx, len(self.actions)).to(torch.float32)

    def condition(self, idx: np.ndarray | torch.Tensor | None = None) -> CompletionCondition:
        """The networks' inputs for clips `idx` (all when None): anchors = first and last frames."""
        idx = np.arange(len(self)) if idx is None else np.asarray(idx)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)  # noqa: E731
        return CompletionCondition(
            start_pose=t(self.pose[idx, 0]), start_orient=t(self.canonical_orient[idx, 0]),
            start_transl=t(self.transl[idx, 0]), start_action=self._one_hot(self.start_action[idx]),
            end_pose=t(self.pose[idx, -1]), end_orient=t(self.canonical_orient[idx, -1]),
            end_transl=t(self.transl[idx, -1]), end_action=self._one_hot(self.end_action[idx]),
            planned=t(self.planned[idx]), scene=t(self.scene[idx]),
            start_yaw=t(self.yaw[idx, 0]), end_yaw=t(self.yaw[idx, -1]))

    def target(self, idx: np.ndarray | torch.Tensor | None = None) -> CompletionTarget:
        idx = np.arange(len(self)) if idx is None else np.asarray(idx)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)  # noqa: E731
        return CompletionTarget(transl=t(self.transl[idx]), yaw=t(self.yaw[idx]),
                                canonical_orient=t(self.canonical_orient[idx]), pose=t(self.pose[idx]))


def clip_windows(corpus: Corpus, frames: int, stride: int) -> list[tuple[str, str, np.ndarray]]:
    """(room_id, sequence_id, row indices (frames,)) of every window, sorted by room, sequence and start."""
    if frames < 2 or stride < 1:
        raise ConfigError(f"clip_windows: frames={frames} >= 2 and stride={stride} >= 1")
    out = []
    keys = sorted(set(zip(corpus.room_id.astype(str), corpus.sequence_id.astype(str))))
    for rid, sid in keys:
        sel = np.flatnonzero((corpus.room_id == rid) & (corpus.sequence_id == sid))
        sel = sel[np.argsort(corpus.frame[sel], kind="stable")]
        breaks = np.flatnonzero(np.diff(corpus.frame[sel]) != 1) + 1
        for run in np.split(sel, breaks):
            for a in range(0, len(run) - frames + 1, stride):
                out.append((rid, sid, run[a:a + frames]))
    return out


def build_clips(corpus: Corpus, corpus_dir: str | Path, frames: int = 60, stride: int = 10, scene_points: int = 256,
                context_half_m: float = 1.5, seed: int = 0, cache_root: str | Path | None = None,
                preprocess: PreprocessConfig = DEFAULT_PREPROCESS) -> ClipSet:
    """All clips of `corpus` (one split, loaded with `load_corpus`) in their local frames.

    Scene points are drawn with a generator seeded by `seed` (the same corpus and seed give the same
    clips). Rooms are preprocessed through `cache_root` (default `<corpus_dir>/cache`).
    """
    corpus_dir = Path(corpus_dir)
    cache_root = Path(cache_root) if cache_root is not None else corpus_dir / "cache"
    windows = clip_windows(corpus, frames, stride)
    if not windows:
        raise ConfigError(f"{corpus_dir}: no continuous run of {frames} frames in this split; build a corpus with "
                          "longer episodes (CorpusConfig.episode_s)")
    # per-frame anchor labels (per sequence, in frame order) and world yaw / heading-free orientation
    labels = np.empty(len(corpus), dtype=object)
    for rid, sid in sorted(set(zip(corpus.room_id.astype(str), corpus.sequence_id.astype(str)))):
        sel = np.flatnonzero((corpus.room_id == rid) & (corpus.sequence_id == sid))
        sel = sel[np.argsort(corpus.frame[sel], kind="stable")]
        labels[sel] = anchor_labels(corpus.action[sel])
    labels = labels.astype(str)
    yaw_w, canon = split_heading(torch.as_tensor(np.array(corpus.global_orient, dtype=np.float64)))
    yaw_w, canon = yaw_w.numpy(), canon.numpy().astype(np.float32)

    gen = torch.Generator().manual_seed(int(seed))
    scenes: dict[str, object] = {}
    c = len(windows)
    d = corpus.pose.shape[1]
    out = {"origin": np.zeros((c, 3)), "heading": np.zeros(c), "transl": np.zeros((c, frames, 3), np.float32),
           "yaw": np.zeros((c, frames), np.float32), "canonical_orient": np.zeros((c, frames, 6), np.float32),
           "pose": np.zeros((c, frames, d), np.float32), "planned": np.zeros((c, frames, 4), np.float32),
           "scene": np.zeros((c, scene_points, 3), np.float32)}
    for i, (rid, _, rows) in enumerate(windows):
        if rid not in scenes:
            mesh = corpus_dir / "rooms" / f"{rid}.ply"
            scenes[rid] = preprocess_scene(mesh, preprocess, cache_root=cache_root) if mesh.exists() else None
        scene = scenes[rid]
        floor_z = float(scene.floor.floor_z) if scene is not None else 0.0
        tw = corpus.transl[rows].astype(np.float64)
        frame = local_frame(tw[0], tw[-1], float(yaw_w[rows[0]]), floor_z)
        tl = points_to_local(frame, tw)
        yl = yaw_to_local(frame, yaw_w[rows])
        out["origin"][i], out["heading"][i] = frame.origin, frame.heading
        out["transl"][i], out["yaw"][i] = tl, yl
        out["canonical_orient"][i], out["pose"][i] = canon[rows], corpus.pose[rows]
        out["planned"][i] = straight_planned(tl[-1, :2], frames, float(yl[0]), float(yl[-1]))
        if scene is None:
            out["scene"][i] = empty_points(scene_points)
        else:
            out["scene"][i] = scene_surface(scene).points(frame, scene_points, context_half_m, gen,
                                                          piece_center(tl[-1, :2]))
    rows0 = np.array([w[2][0] for w in windows])
    rows1 = np.array([w[2][-1] for w in windows])
    return ClipSet(room_id=np.array([w[0] for w in windows]), sequence_id=np.array([w[1] for w in windows]),
                   start_frame=corpus.frame[rows0].astype(np.int64), start_action=labels[rows0],
                   end_action=labels[rows1], **out)


__all__ = ["anchor_labels", "ClipSet", "clip_windows", "build_clips"]
