"""Stage 3 at inference (supplement, "inference"): a whole sequence of anchors and planned paths → one motion.

Each planned path is split into equal pieces of at most `CompletionConfig.piece_length_m`; every
split point gets an intermediate "walk" anchor (pose from the anchor pose CVAE, placed on the path with
the path's heading); the Path Refiner + Motion Synthesizer complete every piece in M frames, all pieces
of a sequence in one batched call; the pieces are moved to the world, pinned to their end anchors and
joined with a short blend so position, velocity and pose stay continuous across the joins. The body
rests `hold_frames` at each interaction anchor; every frame gets a corpus label (the anchor's action, the
transition of the piece leaving or reaching it, or walk: `completion.labels`). `method="linear"` is the baseline of Table 3: the
planned path as trajectory and poses interpolated linearly between the anchors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import torch
from scipy import ndimage

from scenemotion.anchors.actions import ANCHOR_ACTIONS, CONTACT_PART, one_hot
from scenemotion.anchors.cvae import PoseCVAE
from scenemotion.body.base import BodyModel
from scenemotion.body.pose_code import rotmat_to_6d, sixd_to_rotmat, split_heading, with_heading
from scenemotion.completion.context import SceneSurface, piece_center
from scenemotion.completion.frames import (
    LocalFrame,
    local_frame,
    orient_to_world,
    points_to_local,
    points_to_world,
    yaw_to_local,
)
from scenemotion.completion.labels import UPRIGHT_ACTIONS, path_labels
from scenemotion.completion.model import CompletionCondition, MotionCompletion
from scenemotion.completion.root_rotation import geodesic_ramp, limit_root_turn
from scenemotion.config import DEFAULT_COMPLETION, CompletionConfig
from scenemotion.errors import ConfigError
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.metrics.paths import arclength
from scenemotion.planning.plan import PlannedPath

CompletionMethod = Literal["ours", "ours_star", "linear"]
COMPLETION_METHODS: tuple[str, ...] = ("ours", "ours_star", "linear")


@dataclass(frozen=True)
class AnchorState:
    """One body state the motion must pass through: an interaction anchor or an intermediate one."""

    action: str
    pose: np.ndarray  #: (D,) pose code
    canonical: np.ndarray  #: (6,) heading-free root orientation (R = Rz(yaw) · R_canonical)
    yaw: float  #: heading, radians (body front (sin yaw, −cos yaw))
    transl: np.ndarray  #: (3,) pelvis position, world


@dataclass(frozen=True)
class CompletedMotion:
    """A completed sequence in the world frame; all per-frame arrays share the first axis T."""

    transl: np.ndarray  #: (T, 3) pelvis
    global_orient: np.ndarray  #: (T, 6)
    pose: np.ndarray  #: (T, D)
    frame_actions: np.ndarray  #: (T,) str: corpus labels, transitions included (`completion.labels`)
    anchor_frames: np.ndarray  #: (N,) frame at which each interaction anchor is reached
    seam_frames: np.ndarray  #: (S,) frames where two completed pieces join
    pieces: int
    fps: float

    @property
    def n_frames(self) -> int:
        return int(len(self.transl))


def anchor_states(actions: Sequence[str], pose: np.ndarray, global_orient: np.ndarray,
                  transl: np.ndarray) -> list[AnchorState]:
    """AnchorStates from one sample of `Anchors` arrays: pose (N, D), global_orient (N, 6), transl (N, 3)."""
    yaw, canonical = split_heading(torch.as_tensor(np.asarray(global_orient), dtype=torch.float32))
    return [AnchorState(a, np.asarray(pose[i], np.float32), canonical[i].numpy(), float(yaw[i]),
                        np.asarray(transl[i], np.float64)) for i, a in enumerate(actions)]


# --- path pieces --------------------------------------------------------------------------------

def piece_count(length_m: float, piece_length_m: float) -> int:
    """Pieces of at most `piece_length_m` a path of `length_m` splits into (at least one). At most, not about:
    every piece takes the same M frames, so the longest piece sets the fastest walk, and a walk faster than
    about 0.8 m/s swings the planted foot faster than 0.1 m per frame (peak ≈ 3.1× the pelvis speed)."""
    return max(1, int(np.ceil(length_m / piece_length_m - 1e-6)))


def connector_lengths(path: PlannedPath) -> tuple[float, float]:
    """Path length (m) off the walkable grid at the start and at the end of `path`: the connectors from an
    off-grid anchor (a seat, a bed) to its approach cell; 0 for an end on the grid."""
    arc = arclength(path.xy)
    on_grid = np.nonzero(~np.asarray(path.connector, bool))[0]
    if not len(on_grid):
        return float(arc[-1]), float(arc[-1])
    return float(arc[on_grid[0]]), float(arc[-1] - arc[on_grid[-1]])


def split_points(length_m: float, start_action: str, end_action: str, config: CompletionConfig,
                 connectors: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Arc lengths (K + 1,) of the piece boundaries of a path, ends included.

    A piece next to an anchor where the body is not upright (sit, lie, squat) covers `transition_piece_m`
    of the path, or the whole connector from the anchor to its approach cell when that is longer
    (`connectors`, m at the start and the end): getting up or down takes most of its M frames, as in the
    corpus' transitions, and the walking anchor between it and the walk stands on walkable floor — not
    inside the bed or the chair the connector crosses. The rest is split into equal pieces of at most
    `piece_length_m`."""
    head = max(config.transition_piece_m, connectors[0]) if start_action not in UPRIGHT_ACTIONS else 0.0
    tail = max(config.transition_piece_m, connectors[1]) if end_action not in UPRIGHT_ACTIONS else 0.0
    if head + tail >= 0.75 * length_m:  # too short for transitions and walking: equal pieces
        n = piece_count(length_m, config.piece_length_m)
        return np.linspace(0.0, length_m, n + 1)
    middle = length_m - head - tail
    n = piece_count(middle, config.piece_length_m)
    inner = head + np.linspace(0.0, middle, n + 1)
    return np.unique(np.concatenate([[0.0], inner, [length_m]]))


def sample_path(path: PlannedPath, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xy (K, 2), floor z (K,), yaw (K,)) of `path` at arc lengths `s` (K,)."""
    arc = arclength(path.xy)
    xy = np.stack([np.interp(s, arc, path.xy[:, k]) for k in range(2)], 1)
    z = np.interp(s, arc, path.z)
    yaw = np.interp(s, arc, np.unwrap(path.yaw))
    return xy, z, yaw


@dataclass(frozen=True)
class Piece:
    """One piece to complete: its end states and the planned path through it (M samples, world)."""

    start: AnchorState
    end: AnchorState
    path_xy: np.ndarray  #: (M, 2)
    path_yaw: np.ndarray  #: (M,)
    floor_z: float  #: floor under the start


def standing_height(body: BodyModel, pose: torch.Tensor, canonical: torch.Tensor, gap_m: float = 0.005) -> np.ndarray:
    """Pelvis height above the floor (B,) that puts the soles of each pose (B, D) on the floor."""
    soles = torch.as_tensor(body.parts[CONTACT_PART["walk"]])
    with torch.no_grad():
        v = body(pose, canonical, torch.zeros(len(pose), 3, dtype=pose.dtype)).vertices
    return (gap_m - v[:, soles, 2].amin(1)).numpy().astype(np.float64)


def intermediate_states(paths: Sequence[PlannedPath], bounds: Sequence[np.ndarray], config: CompletionConfig,
                        pose_model: PoseCVAE, body: BodyModel, generator: torch.Generator) -> list[list[AnchorState]]:
    """Intermediate anchors at the inner piece boundaries `bounds` of every path (`split_points`)."""
    splits = [b[1:-1] for b in bounds]
    total = int(sum(len(s) for s in splits))
    if total == 0:
        return [[] for _ in paths]
    action = config.intermediate_action
    x, _ = pose_model.sample([action] * total, generator=generator)
    d = pose_model.pose_dim
    pose, canonical = x[:, :d], rotmat_to_6d(sixd_to_rotmat(x[:, d:]))
    height = standing_height(body, pose, canonical)
    out, k = [], 0
    for p, s in zip(paths, splits):
        xy, z, yaw = sample_path(p, s)
        states = []
        for j in range(len(s)):
            transl = np.array([xy[j, 0], xy[j, 1], z[j] + height[k]])
            states.append(AnchorState(action, pose[k].numpy(), canonical[k].numpy(), float(yaw[j]), transl))
            k += 1
        out.append(states)
    return out


def make_pieces(anchors: Sequence[AnchorState], paths: Sequence[PlannedPath], inter: Sequence[Sequence[AnchorState]],
                all_bounds: Sequence[np.ndarray], frames: int) -> list[list[Piece]]:
    """Per path, its pieces between consecutive states (anchor, intermediates…, next anchor)."""
    out = []
    for i, (p, mids, bounds) in enumerate(zip(paths, inter, all_bounds)):
        states = [anchors[i], *mids, anchors[i + 1]]
        pieces = []
        for j in range(len(states) - 1):
            s = np.linspace(bounds[j], bounds[j + 1], frames)
            xy, z, yaw = sample_path(p, s)
            pieces.append(Piece(states[j], states[j + 1], xy, yaw, float(z[0])))
        out.append(pieces)
    return out


# --- conditions and completion -------------------------------------------------------------------

def piece_frames(pieces: Sequence[Piece]) -> list[LocalFrame]:
    return [local_frame(pc.start.transl, pc.end.transl, pc.start.yaw, pc.floor_z) for pc in pieces]


def conditions(pieces: Sequence[Piece], frames: Sequence[LocalFrame], surface: SceneSurface, config: CompletionConfig,
               generator: torch.Generator) -> CompletionCondition:
    """The batched network condition of `pieces` (B), each in its own local frame."""
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    acts = list(ANCHOR_ACTIONS)

    def states(which: str) -> tuple[torch.Tensor, ...]:
        st = [getattr(pc, which) for pc in pieces]
        local = [points_to_local(fr, s.transl[None])[0] for fr, s in zip(frames, st)]
        return (f32(np.stack([s.pose for s in st])), f32(np.stack([s.canonical for s in st])), f32(np.stack(local)),
                one_hot([s.action for s in st], acts).float())

    planned = []
    for pc, fr in zip(pieces, frames):
        xy = points_to_local(fr, np.column_stack([pc.path_xy, np.full(len(pc.path_xy), fr.origin[2])]))[:, :2]
        yaw = yaw_to_local(fr, pc.path_yaw)
        planned.append(np.column_stack([xy, np.cos(yaw), np.sin(yaw)]))
    # the context box is centred on the piece's midpoint, as in training
    scene = np.stack([surface.points(fr, config.scene_points, config.context_half_m, generator,
                                     center_xy=piece_center(points_to_local(fr, pc.end.transl[None])[0, :2]))
                      for pc, fr in zip(pieces, frames)])
    sp, so, st, sa = states("start")
    ep, eo, et, ea = states("end")
    return CompletionCondition(start_pose=sp, start_orient=so, start_transl=st, start_action=sa,
                               end_pose=ep, end_orient=eo, end_transl=et, end_action=ea,
                               planned=f32(np.stack(planned)), scene=f32(scene),
                               start_yaw=f32([yaw_to_local(fr, pc.start.yaw) for pc, fr in zip(pieces, frames)]),
                               end_yaw=f32([yaw_to_local(fr, pc.end.yaw) for pc, fr in zip(pieces, frames)]))


@dataclass(frozen=True)
class PieceMotion:
    """Completed pieces in the world frame: (B, M, ...) arrays."""

    transl: np.ndarray  #: (B, M, 3)
    orient: np.ndarray  #: (B, M, 6) root orientation, world (`root_rotation`: never split into heading + rest)
    pose: np.ndarray  #: (B, M, D)


def complete_pieces(pieces: Sequence[Piece], model: MotionCompletion | None, surface: SceneSurface | None,
                    config: CompletionConfig, method: str, generator: torch.Generator) -> PieceMotion:
    """Complete every piece (one batched network call) and bring it to the world frame."""
    frames = piece_frames(pieces)
    m = config.frames
    if method == "linear":
        s = np.linspace(0.0, 1.0, m)[None, :, None]
        start = lambda name: np.stack([getattr(pc.start, name) for pc in pieces])[:, None]  # noqa: E731
        end = lambda name: np.stack([getattr(pc.end, name) for pc in pieces])[:, None]  # noqa: E731
        z = (1 - s[..., 0]) * start("transl")[..., 2] + s[..., 0] * end("transl")[..., 2]
        transl = np.concatenate([np.stack([pc.path_xy for pc in pieces]), z[..., None]], -1)
        yaw = np.stack([pc.path_yaw for pc in pieces])
        canonical = orthonormal_6d((1 - s) * start("canonical") + s * end("canonical"))
        orient = with_heading(torch.as_tensor(canonical.reshape(-1, 6)), torch.as_tensor(yaw.reshape(-1))).numpy()
        orient = orient.reshape(len(pieces), m, 6)
        pose = (1 - s) * start("pose") + s * end("pose")
    else:
        if model is None or surface is None:
            raise ConfigError(f"completion method {method!r} needs the trained completion model")
        cond = conditions(pieces, frames, surface, config, generator)
        with torch.no_grad():
            out = model.sample(cond, generator, path_refiner=(method == "ours"))
        t_local, o_local = out.transl.numpy().astype(np.float64), out.global_orient().numpy().astype(np.float64)
        transl = np.stack([points_to_world(fr, t_local[b]) for b, fr in enumerate(frames)])
        orient = np.stack([limit_root_turn(orient_to_world(fr, o_local[b])) for b, fr in enumerate(frames)])
        pose = out.pose.numpy().astype(np.float64)
        # the decoders emit one token per `patch` frames; a moving average over exactly that many frames
        # removes the period-`patch` stutter at token boundaries (the ends are re-pinned afterwards)
        size = int(getattr(model, "patch", 1))
        if size > 1:
            transl, orient, pose = (ndimage.uniform_filter1d(x, size=size, axis=1, mode="nearest")
                                    for x in (transl, orient, pose))
    return PieceMotion(transl, orthonormal_6d(orient), pose)


def pin_to_states(motion: PieceMotion, pieces: Sequence[Piece]) -> PieceMotion:
    """Add to each piece the linear ramp of residuals that makes frame 0 its start state and frame M−1 its
    end state exactly (the networks get close; the joins must be exact); the root's residual rotations
    fade by angle (`root_rotation.geodesic_ramp`)."""
    m = motion.transl.shape[1]
    s = np.linspace(0.0, 1.0, m)[None, :, None]

    def ramp(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return x + (1 - s) * (a[:, None] - x[:, :1]) + s * (b[:, None] - x[:, -1:])

    get = lambda which, name: np.stack([np.asarray(getattr(getattr(pc, which), name), float) for pc in pieces])  # noqa: E731
    transl = ramp(motion.transl, get("start", "transl"), get("end", "transl"))
    orient = geodesic_ramp(motion.orient, np.stack([state_orient(pc.start) for pc in pieces]),
                           np.stack([state_orient(pc.end) for pc in pieces]))
    pose = ramp(motion.pose, get("start", "pose"), get("end", "pose"))
    return PieceMotion(transl, orient, pose)


def state_orient(state: AnchorState) -> np.ndarray:
    """(6,) world root orientation Rz(yaw) · R_canonical of an anchor state."""
    return with_heading(torch.as_tensor(state.canonical[None], dtype=torch.float64),
                        torch.as_tensor([state.yaw], dtype=torch.float64)).numpy()[0]


def blend_seams(x: np.ndarray, seams: np.ndarray, half_width: int) -> np.ndarray:
    """(T, F) with the frames within `half_width` of each seam pulled towards a Gaussian-smoothed copy,
    weight 1 at the seam tapering to 0 (raised cosine): removes velocity kinks where two pieces meet."""
    if half_width < 1 or not len(seams) or len(x) < 3:
        return x
    smooth = ndimage.gaussian_filter1d(x, sigma=half_width / 2.0, axis=0, mode="nearest")
    t = np.arange(len(x))[:, None]
    dist = np.abs(t - np.asarray(seams)[None, :]).min(1)
    w = np.where(dist <= half_width, 0.5 * (1 + np.cos(np.pi * dist / (half_width + 1))), 0.0)[:, None]
    return x + w * (smooth - x)


def pin_frames(x: np.ndarray, frames: np.ndarray, targets: np.ndarray, half_width: int) -> np.ndarray:
    """(T, F) with x[frames[i]] == targets[i] exactly: each residual is spread over ±`half_width` frames
    with a triangular weight (1 at the frame), so pinning adds no step."""
    out = x.copy()
    t = np.arange(len(x))
    for f, target in zip(frames, targets):
        weight = np.clip(1.0 - np.abs(t - f) / (half_width + 1.0), 0.0, None)[:, None]
        out = out + weight * (np.asarray(target, float)[None] - out[f][None])
    return out


def orthonormal_6d(x: np.ndarray) -> np.ndarray:
    """Re-orthonormalise 6D rotations (..., 6); pose codes (..., 6k) per bone."""
    shape = x.shape
    t = torch.as_tensor(x.reshape(-1, 6), dtype=torch.float32)
    return rotmat_to_6d(sixd_to_rotmat(t)).numpy().reshape(shape).astype(np.float64)


def complete_sequence(scene: PreprocessedScene, anchors: Sequence[AnchorState], paths: Sequence[PlannedPath],
                      model: MotionCompletion | None, pose_model: PoseCVAE, body: BodyModel,
                      config: CompletionConfig = DEFAULT_COMPLETION, seed: int = 0, method: str = "ours",
                      surface: SceneSurface | None = None) -> CompletedMotion:
    """The motion through `anchors` (N) along `paths` (N − 1, path i from anchor i to anchor i + 1).

    method: "ours" (Path Refiner + Motion Synthesizer), "ours_star" (no Path Refiner: the planned path is the
    trajectory), "linear" (baseline). The same inputs and seed give the same motion.
    """
    if method not in COMPLETION_METHODS:
        raise ConfigError(f"unknown completion method {method!r}; use one of: {', '.join(COMPLETION_METHODS)}")
    if len(paths) != len(anchors) - 1 or not anchors:
        raise ConfigError(f"complete_sequence: {len(anchors)} anchors need {max(len(anchors) - 1, 0)} paths, "
                          f"got {len(paths)}")
    gen = torch.Generator().manual_seed(int(seed))
    h, m = config.hold_frames, config.frames
    bounds = [split_points(p.length_m, anchors[i].action, anchors[i + 1].action, config, connector_lengths(p))
              for i, p in enumerate(paths)]
    inter = intermediate_states(paths, bounds, config, pose_model, body, gen)
    per_path = make_pieces(anchors, paths, inter, bounds, m)
    flat = [pc for pieces in per_path for pc in pieces]
    if flat:
        if surface is None and method != "linear":
            surface = SceneSurface(scene)
        done = pin_to_states(complete_pieces(flat, model, surface, config, method, gen), flat)

    def hold(a: AnchorState, n: int) -> list[np.ndarray]:
        return [np.repeat(a.transl[None], n, 0), np.repeat(state_orient(a)[None], n, 0),
                np.repeat(a.pose[None].astype(float), n, 0)]

    chunks: list[list[np.ndarray]] = [hold(anchors[0], h + 1)]
    labels = [np.full(h + 1, anchors[0].action, dtype=object)]
    anchor_frames, seams, interaction_seams = [0], [], []
    t, b = h + 1, 0
    for i, pieces in enumerate(per_path):
        piece_labels = path_labels(anchors[i].action, anchors[i + 1].action, len(pieces), m - 1,
                                   config.intermediate_action)
        for j in range(len(pieces)):
            sl = slice(1, None)  # frame 0 repeats the previous frame (the same state)
            chunks.append([done.transl[b, sl], done.orient[b, sl], done.pose[b, sl]])
            labels.append(piece_labels[j])
            if j > 0:
                seams.append(t - 1)
            t += m - 1
            b += 1
        anchor_frames.append(t - 1)
        chunks.append(hold(anchors[i + 1], h))
        labels.append(np.full(h, anchors[i + 1].action, dtype=object))
        interaction_seams.append(t - 1)
        t += h
    transl, orient, pose = (np.concatenate([c[k] for c in chunks]) for k in range(3))
    frame_actions = np.concatenate(labels).astype(str)
    frame_actions[anchor_frames] = [a.action for a in anchors]  # the frame where an anchor is reached is that anchor
    seams_a = np.asarray(seams, int)
    w = config.seam_blend_frames
    # joins between pieces and the starts / stops at interaction anchors are blended alike; the anchor
    # frames are then pinned back onto their anchors (a triangular correction over the same window)
    joins = np.asarray(sorted({*seams, *anchor_frames[1:], *(f + 1 for f in anchor_frames[:-1])}), int)
    joins = joins[(joins > 0) & (joins < len(transl) - 1)]
    frames_a = np.asarray(anchor_frames, int)
    transl, orient, pose = (blend_seams(x, joins, w) for x in (transl, orient, pose))
    transl = pin_frames(transl, frames_a, np.stack([a.transl for a in anchors]), w)
    orient = pin_frames(orient, frames_a, np.stack([state_orient(a) for a in anchors]), w)
    pose = pin_frames(pose, frames_a, np.stack([a.pose for a in anchors]).astype(float), w)
    orient, pose = orthonormal_6d(orient), orthonormal_6d(pose)
    return CompletedMotion(transl=transl.astype(np.float32), global_orient=orient.astype(np.float32),
                           pose=pose.astype(np.float32),
                           frame_actions=frame_actions, anchor_frames=np.asarray(anchor_frames),
                           seam_frames=seams_a, pieces=len(flat), fps=config.fps)
