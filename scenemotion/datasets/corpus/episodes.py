"""Episodes of a person in a room: walk to a spot, sit / lie / squat / stand there, get up, walk on.

One episode is a continuous motion at `fps` with a label per frame: the actions `walk`, `stand`,
`sit`, `lie`, `squat` and the transitions `stand_to_sit`, `sit_to_stand`, `sit_to_lie`, `lie_to_sit`,
`stand_to_squat`, `squat_to_stand` (`stand_to_lie` is kept as a label for other data; the corpus lies
down from sitting on the edge, see `bedside`). Interactions happen at the room's furniture (from its
`<room>.furniture.json`): seats (chairs, sofas, bed edges), beds and sofas to lie on, and free floor.
Every choice comes from the episode's generator.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from scenemotion.datasets.corpus.bedside import feet_on_floor, lie_down, settled_blend
from scenemotion.datasets.corpus.gait import RigGeometry, walk
from scenemotion.datasets.corpus.kinematics import heading_yaw, slerp_rotations, smoothstep, yaw_matrix
from scenemotion.datasets.corpus.paths import NoPathError, corpus_path, nearest_walkable, walkable_components
from scenemotion.datasets.corpus.placement import Placement, Poser, place
from scenemotion.datasets.corpus.poses import (
    axis_rotation,
    lie_pose,
    lying_orientation,
    sit_pose,
    squat_pose,
    stand_pose,
)
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.layout import FurnitureItem, FurnitureLayout

log = logging.getLogger(__name__)

ACTIONS = ("walk", "stand", "sit", "lie", "squat")
TRANSITIONS = ("stand_to_sit", "sit_to_stand", "stand_to_lie", "lie_to_sit", "stand_to_squat", "squat_to_stand",
               "sit_to_lie")
LABELS = ACTIONS + TRANSITIONS
#: how often each activity is chosen when it is available in the room
ACTIVITY_WEIGHTS = {"sit": 0.35, "lie": 0.2, "squat": 0.2, "stand": 0.25}
APPROACH_M = 0.35  #: standing spot this far in front of a seat's or bed's edge


@dataclass
class State:
    """One frame: local rotations (N, 3, 3), root rotation (3, 3), root position (3,)."""

    local: np.ndarray
    root: np.ndarray
    transl: np.ndarray


@dataclass
class Track:
    """Frames appended so far: local (T, N, 3, 3), root (T, 3, 3), transl (T, 3), labels (T,)."""

    local: list[np.ndarray] = field(default_factory=list)
    root: list[np.ndarray] = field(default_factory=list)
    transl: list[np.ndarray] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)

    def add(self, local: np.ndarray, root: np.ndarray, transl: np.ndarray, label: str) -> None:
        self.local.append(local)
        self.root.append(root)
        self.transl.append(transl)
        self.labels.extend([label] * len(local))

    @property
    def last(self) -> State:
        return State(self.local[-1][-1], self.root[-1][-1], self.transl[-1][-1])

    @property
    def n_frames(self) -> int:
        return len(self.labels)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (np.concatenate(self.local), np.concatenate(self.root), np.concatenate(self.transl),
                np.array(self.labels))


def blend(a: State, b: State, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n` frames easing from a to b (a excluded, b included): per-bone slerp, root slerp, smooth position."""
    t = smoothstep(np.arange(1, n + 1) / n)
    local = slerp_rotations(a.local, b.local, t)
    root = slerp_rotations(a.root[None], b.root[None], t)[:, 0]
    transl = a.transl[None] + t[:, None] * (b.transl - a.transl)[None]
    return local, root, transl


def hold(state: State, n: int, rng: np.random.Generator, bone_names: tuple[str, ...],
         fps: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n` frames of a held pose with slow breathing and head motion (a degree or two)."""
    local = np.repeat(state.local[None], n, axis=0)
    t = np.arange(n) / fps
    names = bone_names
    breathe = 1.2 * np.sin(2 * np.pi * t / rng.uniform(3.0, 5.0) + rng.uniform(0, 2 * np.pi))
    look = 3.0 * np.sin(2 * np.pi * t / rng.uniform(4.0, 8.0) + rng.uniform(0, 2 * np.pi))
    i_spine, i_neck = names.index("spine02"), names.index("neck02")
    for f in range(n):
        local[f, i_spine] = axis_rotation("x", breathe[f]) @ local[f, i_spine]
        local[f, i_neck] = axis_rotation("z", look[f]) @ local[f, i_neck]
    return local, np.repeat(state.root[None], n, axis=0), np.repeat(state.transl[None], n, axis=0)


class RoomEpisodes:
    """Generates episodes in one preprocessed room with its furniture layout."""

    def __init__(self, pre: PreprocessedScene, layout: FurnitureLayout, poser: Poser, fps: float = 30.0,
                 body_radius_m: float = 0.2, settle_transitions: bool = False) -> None:
        self.pre, self.layout, self.poser, self.fps = pre, layout, poser, fps
        self.settle_transitions = settle_transitions
        self.floor = pre.floor
        self.floor_z = pre.floor.floor_z
        self.body_radius_m = body_radius_m
        self.rig = RigGeometry.from_joints(poser.joint_names, poser.rest_joints)
        self.components = walkable_components(self.floor)
        if self.components.max() == 0:
            raise NoPathError(f"{pre.scene_digest[:12]} ({layout.kind} room): no walkable floor for the corpus; "
                              "check the room mesh and the body radius")
        self.main_component = np.bincount(self.components.reshape(-1))[1:].argmax() + 1
        self.main_mask = self.components == self.main_component
        self.main_cells = np.argwhere(self.main_mask)
        self.seats = [i for i in layout.items if i.label in ("chair", "sofa", "bed") and i.surface_height_m]
        self.beds = [i for i in layout.items if i.label in ("bed", "sofa") and i.surface_height_m]

    # ---- where --------------------------------------------------------------------------

    def _walkable_near(self, xy: np.ndarray, within_m: float = 0.45) -> np.ndarray | None:
        cell = nearest_walkable(self.floor, xy, self.main_mask)
        centre = self.floor.center_of(cell)
        return centre if np.linalg.norm(centre - xy) <= within_m else None

    def random_floor_spot(self, rng: np.random.Generator) -> np.ndarray:
        return self.floor.center_of(self.main_cells[rng.integers(len(self.main_cells))])

    def seat_site(self, item: FurnitureItem, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        """(seat point xy, facing direction, yaw) for sitting on `item`; bed edges face out of a long side."""
        c, f = np.asarray(item.center), np.asarray(item.front)
        w, d, _ = item.size_m
        lateral = np.array([f[1], -f[0]])  # along the item's width (perpendicular to its front)
        if item.label == "bed":
            side = lateral if rng.random() < 0.5 else -lateral
            along = rng.uniform(-0.2, 0.2) * d
            point = c + side * (w / 2 - 0.25) + f * along
            return point, side, float(heading_yaw(side))
        spread = 0.3 * max(w - 0.6, 0.0) if item.label == "sofa" else 0.0
        point = c + lateral * rng.uniform(-spread, spread) - f * 0.1 * d
        return point, f, float(item.yaw_rad)

    # ---- what ---------------------------------------------------------------------------

    def _place_sit(self, item: FurnitureItem, rng: np.random.Generator) -> tuple[Placement, np.ndarray, np.ndarray] | None:
        for _ in range(4):
            point, facing, yaw = self.seat_site(item, rng)
            pose = sit_pose(self.poser.bone_names, rng, seat_height_m=float(item.surface_height_m))
            placed = place(self.poser, pose.rotations, yaw_matrix(yaw), "buttocks", point,
                           self.floor_z + float(item.surface_height_m), self.pre.sdf, search_dir=facing)
            if placed is not None:
                return placed, pose.rotations, facing
        return None

    def _place_lie(self, item: FurnitureItem, rng: np.random.Generator) -> tuple[Placement, np.ndarray] | None:
        c, f = np.asarray(item.center), np.asarray(item.front)
        for _ in range(4):
            side = bool(rng.random() < 0.4)
            pose = lie_pose(self.poser.bone_names, rng, side=side)
            if item.label == "bed":
                yaw, search = float(item.yaw_rad), f  # head towards the headboard, slide towards the foot
                point = c + f * rng.uniform(0.0, 0.1) * item.size_m[1]
            else:  # sofa: along its width, head at either arm, away from the backrest
                yaw = float(item.yaw_rad) + (np.pi / 2 if rng.random() < 0.5 else -np.pi / 2)
                search, point = f, c + f * 0.05 * item.size_m[1]
            root = yaw_matrix(yaw) @ lying_orientation(side, left_side_down=bool(rng.random() < 0.5))
            placed = place(self.poser, pose.rotations, root, "lowest", point,
                           self.floor_z + float(item.surface_height_m), self.pre.sdf, search_dir=search)
            if placed is not None:
                return placed, pose.rotations
        return None

    def _stand_at(self, xy: np.ndarray, yaw: float, rng: np.random.Generator, squat: bool = False) -> State | None:
        pose = (squat_pose if squat else stand_pose)(self.poser.bone_names, rng)
        placed = place(self.poser, pose.rotations, yaw_matrix(yaw), "soles", xy, self.floor_z, self.pre.sdf)
        return None if placed is None else State(pose.rotations, placed.root, placed.transl)

    # ---- how ----------------------------------------------------------------------------

    def _seconds(self, rng: np.random.Generator, lo: float, hi: float) -> int:
        return max(2, int(round(rng.uniform(lo, hi) * self.fps)))

    def _walk_to(self, track: Track, xy: np.ndarray, rng: np.random.Generator) -> None:
        start = track.last
        here = start.transl[:2]
        if np.linalg.norm(xy - here) < 0.3:
            return
        path = corpus_path(self.floor, here, xy, self.body_radius_m, rng, components=self.components)
        yaw = float(np.arctan2(-start.root[0, 1], start.root[0, 0]))
        w = walk(path, self.floor_z, yaw, self.poser.bone_names, self.rig, rng, fps=self.fps)
        first = State(w.local[0], w.root[0], w.transl[0])
        track.add(*blend(start, first, 8), "stand")
        track.add(w.local[1:], w.root[1:], w.transl[1:], "walk")

    def _stand_up_to(self, track: Track, xy: np.ndarray, yaw: float, rng: np.random.Generator, label: str,
                     settled: bool = False) -> bool:
        """Blend from the last frame to standing at `xy`; `settled`: every frame on the support under it."""
        stand = self._stand_at(xy, yaw, rng)
        if stand is None:
            return False
        n = self._seconds(rng, 0.9, 1.3)
        track.add(*self._blend(track.last, stand, n, settled), label)
        return True

    def _blend(self, a: State, b: State, n: int, settled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`n` frames from a to b (`blend`), each settled onto the support under it when `settled`
        (`bedside.settled_blend`)."""
        if not settled:
            return blend(a, b, n)
        return settled_blend(self.poser, self.pre.sdf, (a.local, a.root, a.transl), (b.local, b.root, b.transl), n)

    def _transition_to(self, track: Track, target: State, label: str, rng: np.random.Generator,
                       seconds: tuple[float, float]) -> None:
        """Blend from the last frame into `target` (slerp turns the short way round); with `settle_transitions`
        every frame is settled onto the support under it: the pelvis eased down in a straight line over knees
        that bend as the slerp goes sinks the feet up to 11 cm into the floor half way down to a squat or a
        chair."""
        track.add(*self._blend(track.last, target, self._seconds(rng, *seconds), self.settle_transitions), label)

    def _hold(self, track: Track, state: State, seconds: tuple[float, float], label: str,
              rng: np.random.Generator) -> None:
        track.add(*hold(state, self._seconds(rng, *seconds), rng, self.poser.bone_names, self.fps), label)

    def _arrive_facing(self, track: Track, seat: Placement, facing: np.ndarray,
                       rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
        """Walk to the standing spot in front of a seat placement and stand there facing `facing`."""
        approach = self._walkable_near(seat.transl[:2] + facing * APPROACH_M)
        if approach is None:
            return None
        yaw = float(heading_yaw(facing))
        self._walk_to(track, approach, rng)
        return (approach, yaw) if self._stand_up_to(track, approach, yaw, rng, "stand") else None

    def activity(self, track: Track, kind: str, rng: np.random.Generator) -> bool:
        """Append one activity (walk there, do it, get back up). False when it could not be placed."""
        if kind == "sit" and self.seats:
            placed = self._place_sit(self.seats[rng.integers(len(self.seats))], rng)
            arrived = None if placed is None else self._arrive_facing(track, placed[0], placed[2], rng)
            if arrived is None:
                return False
            (placement, local, _), (approach, yaw) = placed, arrived
            sit = State(local, placement.root, placement.transl)
            self._transition_to(track, sit, "stand_to_sit", rng, (1.0, 1.4))
            self._hold(track, sit, (2.0, 6.0), "sit", rng)
            return self._stand_up_to(track, approach, yaw, rng, "sit_to_stand", settled=self.settle_transitions)
        if kind == "lie" and self.beds:
            return self._lie(track, self.beds[rng.integers(len(self.beds))], rng)
        if kind in ("squat", "stand"):
            spot = self.random_floor_spot(rng)
            yaw = float(rng.uniform(-np.pi, np.pi))
            self._walk_to(track, spot, rng)
            if not self._stand_up_to(track, spot, yaw, rng, "stand"):
                return False
            if kind == "stand":
                self._hold(track, track.last, (1.0, 3.0), "stand", rng)
                return True
            squat = self._stand_at(spot, yaw, rng, squat=True)
            if squat is None:
                return False
            self._transition_to(track, squat, "stand_to_squat", rng, (0.8, 1.2))
            self._hold(track, squat, (1.5, 4.0), "squat", rng)
            return self._stand_up_to(track, spot, yaw, rng, "squat_to_stand", settled=self.settle_transitions)
        return False

    def _lie(self, track: Track, item: FurnitureItem, rng: np.random.Generator) -> bool:
        """Walk to the edge of a bed or sofa, sit down on it, lie down, lie, sit back up on the edge, stand up.

        The edge seat is a sit placement on the same item with the feet put down on the floor; sitting down
        on it and standing up from it are blends settled onto the support (`bedside.settled_blend`), lying
        down and getting up go through sitting along the bed (`bedside.lie_down`). The draws from `rng` are
        those the single stand -> lie -> sit blends made before (one duration per transition, the holds,
        the stand pose); the new choices (sit hold on the edge, how the legs come up) come from a child
        generator spawned from it, which leaves `rng`'s stream, and with it the activities after this one,
        as they were.
        """
        lying = self._place_lie(item, rng)
        sitting = self._place_sit(item, rng) if lying is not None else None
        if sitting is None:
            return False
        (lie_placement, lie_local), (sit_placement, sit_local, facing) = lying, sitting
        sit_local, sit_transl = feet_on_floor(self.poser, self.pre.sdf, self.rig, sit_local, sit_placement.root,
                                              sit_placement.transl, facing, self.floor_z)
        edge = State(sit_local, sit_placement.root, sit_transl)
        arrived = self._arrive_facing(track, replace(sit_placement, transl=sit_transl), facing, rng)
        if arrived is None:
            return False
        approach, yaw = arrived
        own = rng.spawn(1)[0]
        lie = State(lie_local, lie_placement.root, lie_placement.transl)
        track.add(*self._blend(track.last, edge, self._seconds(rng, 1.0, 1.4), True), "stand_to_sit")
        self._hold(track, edge, (0.4, 1.0), "sit", own)
        down = lie_down(self.poser, self.pre.sdf, (edge.local, edge.root, edge.transl),
                        (lie.local, lie.root, lie.transl), own, self.fps)
        track.add(*(x[1:] for x in down), "sit_to_lie")
        self._hold(track, lie, (3.0, 8.0), "lie", rng)
        rng.uniform()  # the draw of the former lie_to_sit duration (now drawn in `lie_down`)
        up = lie_down(self.poser, self.pre.sdf, (edge.local, edge.root, edge.transl),
                      (lie.local, lie.root, lie.transl), own, self.fps)
        track.add(*(x[::-1][1:] for x in up), "lie_to_sit")
        self._hold(track, edge, (0.7, 1.5), "sit", rng)
        return self._stand_up_to(track, approach, yaw, rng, "sit_to_stand", settled=True)

    def episode(self, rng: np.random.Generator, duration_s: float) -> Track:
        """A continuous episode of about `duration_s` seconds, starting standing at a random spot."""
        track = Track()
        start = None
        while start is None:
            start = self._stand_at(self.random_floor_spot(rng), float(rng.uniform(-np.pi, np.pi)), rng)
        self._hold(track, start, (0.5, 1.5), "stand", rng)
        kinds = [k for k in ACTIVITY_WEIGHTS if (k != "sit" or self.seats) and (k != "lie" or self.beds)]
        weights = np.array([ACTIVITY_WEIGHTS[k] for k in kinds])
        failures = 0
        # every available activity once (even past `duration_s`), in a random order, then drawn by weight
        queue = [kinds[i] for i in rng.permutation(len(kinds))]
        while (queue or track.n_frames < duration_s * self.fps) and failures < 20:
            from_queue = bool(queue)
            kind = queue.pop(0) if queue else kinds[rng.choice(len(kinds), p=weights / weights.sum())]
            checkpoint = _checkpoint(track)
            try:
                done = self.activity(track, kind, rng)
            except NoPathError:
                done = False
            if not done:
                log.debug("%s: could not do %r, trying another activity", self.layout.kind, kind)
                _rollback(track, checkpoint)
                failures += 1
                if from_queue:
                    queue.append(kind)  # try it again later, from wherever the person is then
        return track


def _checkpoint(track: Track) -> tuple[int, int]:
    return len(track.local), len(track.labels)


def _rollback(track: Track, checkpoint: tuple[int, int]) -> None:
    chunks, frames = checkpoint
    del track.local[chunks:], track.root[chunks:], track.transl[chunks:], track.labels[frames:]
