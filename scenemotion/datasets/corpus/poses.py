"""Parametric body poses for the procedural corpus, as per-bone local rotations of Anny's rig.

Rotations follow the pose code's convention (`scenemotion.body.pose_code`): relative to the parent,
in the world-aligned axes of the rest pose (z up, the body facing −Y, its left side at +x). So a
rotation about +x by a negative angle swings a thigh or an upper arm forward, a positive one bends a
knee, and a positive rotation of the spine about +x leans the torso forward.

Every pose takes a `numpy.random.Generator` and varies its parameters (seat lean, leg spread, arm
placement, ...) within ranges that stay physically sensible; the same generator state gives the same
pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPINE = ("spine05", "spine04", "spine03", "spine02", "spine01")
NECK = ("neck01", "neck02", "neck03")


def axis_rotation(axis: str, degrees: float) -> np.ndarray:
    """(3, 3) rotation about a world axis 'x', 'y' or 'z' by `degrees`."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    raise ValueError(f"axis must be x, y or z, got {axis!r}")


def euler_xyz(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """Rotation about z, then y, then x (degrees), all in rest-pose world axes: R = Rz Ry Rx."""
    return axis_rotation("z", z) @ axis_rotation("y", y) @ axis_rotation("x", x)


@dataclass
class Pose:
    """Local rotations (N, 3, 3) of the rig's bones (the pose code's bones, in their order)."""

    bone_names: tuple[str, ...]
    rotations: np.ndarray

    @classmethod
    def rest(cls, bone_names: tuple[str, ...]) -> "Pose":
        return cls(tuple(bone_names), np.tile(np.eye(3), (len(bone_names), 1, 1)))

    def set(self, bone: str, rotation: np.ndarray) -> "Pose":
        self.rotations[self.bone_names.index(bone)] = rotation
        return self


def _spread(pose: Pose, bones: tuple[str, ...], x: float = 0.0, y: float = 0.0, z: float = 0.0) -> None:
    """Spread a rotation evenly over a chain of bones (a lean over the five spine bones)."""
    n = len(bones)
    for b in bones:
        pose.set(b, euler_xyz(x / n, y / n, z / n))


def _arms(pose: Pose, rng: np.random.Generator, shoulder_flex: tuple[float, float], elbow: tuple[float, float],
          down: tuple[float, float] = (25.0, 38.0)) -> None:
    """Both arms: lowered from Anny's A-pose by `down`, then swung forward by `shoulder_flex`.

    `elbow` is flexion beyond the rest pose, whose elbows are already bent by about 50°: negative
    values straighten the arm.
    """
    for side, sign in (("L", 1.0), ("R", -1.0)):
        lower = axis_rotation("y", sign * rng.uniform(*down))
        pose.set(f"upperarm01.{side}", axis_rotation("x", -rng.uniform(*shoulder_flex)) @ lower)
        pose.set(f"lowerarm01.{side}", axis_rotation("x", -rng.uniform(*elbow)))


def stand_pose(bone_names: tuple[str, ...], rng: np.random.Generator) -> Pose:
    """Upright, arms near the body, small variations of posture and head."""
    pose = Pose.rest(bone_names)
    _spread(pose, SPINE, x=rng.uniform(-4, 6), y=rng.uniform(-3, 3), z=rng.uniform(-5, 5))
    _spread(pose, NECK, x=rng.uniform(-8, 10), z=rng.uniform(-15, 15))
    _arms(pose, rng, shoulder_flex=(-8, 12), elbow=(-45, -15), down=(8, 22))
    for side, sign in (("L", 1.0), ("R", -1.0)):
        pose.set(f"upperleg01.{side}", euler_xyz(x=rng.uniform(-3, 3), y=-sign * rng.uniform(0, 4)))
    return pose


def sit_pose(bone_names: tuple[str, ...], rng: np.random.Generator, seat_height_m: float = 0.45) -> Pose:
    """Seated: thighs about horizontal, shins towards the floor, a forward or backward lean, hands on the thighs.

    A lower seat bends the knees more (the feet stay on the floor).
    """
    pose = Pose.rest(bone_names)
    hip = rng.uniform(78, 98)
    knee = float(np.clip(hip + rng.uniform(-8, 12) + 120 * (0.45 - seat_height_m), 60, 125))
    spread = rng.uniform(2, 12)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        pose.set(f"upperleg01.{side}", euler_xyz(x=-hip, y=-sign * spread))
        pose.set(f"lowerleg01.{side}", euler_xyz(x=knee))
        pose.set(f"foot.{side}", euler_xyz(x=hip - knee))  # keep the sole parallel to the floor
    _spread(pose, SPINE, x=rng.uniform(-12, 18), z=rng.uniform(-6, 6))
    _spread(pose, NECK, x=rng.uniform(-5, 15), z=rng.uniform(-20, 20))
    _arms(pose, rng, shoulder_flex=(5, 25), elbow=(-25, 5))
    return pose


def lie_pose(bone_names: tuple[str, ...], rng: np.random.Generator, side: bool) -> Pose:
    """Lying: supine (nearly straight, knees slightly bent) or on the side (hips and knees bent, arms forward)."""
    pose = Pose.rest(bone_names)
    if side:
        hip, knee = rng.uniform(25, 55), rng.uniform(30, 70)
        for s in ("L", "R"):
            pose.set(f"upperleg01.{s}", euler_xyz(x=-hip - rng.uniform(-8, 8)))
            pose.set(f"lowerleg01.{s}", euler_xyz(x=knee + rng.uniform(-8, 8)))
        _spread(pose, SPINE, x=rng.uniform(5, 20))
        _arms(pose, rng, shoulder_flex=(40, 80), elbow=(20, 70))
    else:
        for s, sign in (("L", 1.0), ("R", -1.0)):
            hip = rng.uniform(0, 15)
            pose.set(f"upperleg01.{s}", euler_xyz(x=-hip, y=-sign * rng.uniform(0, 8)))
            pose.set(f"lowerleg01.{s}", euler_xyz(x=hip + rng.uniform(0, 10)))
            pose.set(f"foot.{s}", euler_xyz(x=rng.uniform(-25, -5)))
        _spread(pose, SPINE, x=rng.uniform(-3, 5))
        _arms(pose, rng, shoulder_flex=(-5, 20), elbow=(-45, -10), down=(30, 45))
    _spread(pose, NECK, x=rng.uniform(0, 12), z=rng.uniform(-25, 25))
    return pose


def squat_pose(bone_names: tuple[str, ...], rng: np.random.Generator) -> Pose:
    """Squatting with flat feet: deep hip and knee flexion, the torso leaning forward, arms in front."""
    pose = Pose.rest(bone_names)
    hip = rng.uniform(95, 120)
    knee = rng.uniform(110, 135)
    spread = rng.uniform(8, 20)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        pose.set(f"upperleg01.{side}", euler_xyz(x=-hip, y=-sign * spread))
        pose.set(f"lowerleg01.{side}", euler_xyz(x=knee))
        pose.set(f"foot.{side}", euler_xyz(x=hip - knee))
    _spread(pose, SPINE, x=rng.uniform(20, 40))
    _spread(pose, NECK, x=rng.uniform(-25, -5))
    _arms(pose, rng, shoulder_flex=(30, 60), elbow=(-20, 20))
    return pose


def lying_orientation(side: bool, left_side_down: bool = True) -> np.ndarray:
    """Root rotation (3, 3) that lays the rest body down with its head towards +Y.

    Supine: the front (−Y) faces up. Side: the left (+x) or right side faces down.
    """
    supine = axis_rotation("x", -90.0)  # +z (head) -> +Y, front −Y -> +z
    if not side:
        return supine
    # roll about the body's long axis (now world Y) so a side faces the mattress
    return axis_rotation("y", 90.0 if left_side_down else -90.0) @ supine
