"""Stage 3's root orientation handled as one rotation: the pinning ramp and the guard against spins."""

from __future__ import annotations

import numpy as np
import torch

from scenemotion.body.pose_code import axis_angle_to_rotmat, rotmat_to_6d, sixd_to_rotmat, split_heading, with_heading
from scenemotion.completion.root_rotation import (
    MAX_ROOT_TURN_DEG,
    REPAIR_TURN_DEG,
    geodesic_ramp,
    limit_root_turn,
    turn_angles,
)


def _sixd(axis_angle: np.ndarray) -> np.ndarray:
    return rotmat_to_6d(axis_angle_to_rotmat(torch.as_tensor(axis_angle, dtype=torch.float64))).numpy()


def _angle_between(a6: np.ndarray, b6: np.ndarray) -> np.ndarray:
    a, b = (sixd_to_rotmat(torch.as_tensor(x, dtype=torch.float64)) for x in (a6, b6))
    cos = ((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos.numpy(), -1, 1)))


def test_the_ramp_pins_both_ends_and_turns_evenly_even_for_a_half_turn() -> None:
    m = 60
    # a body lying still; its end must turn 170° about a tilted axis, its start 20° about another
    still = np.repeat(_sixd(np.array([[np.pi / 2, 0.0, 0.0]])), m, 0)[None]
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    end = rotmat_to_6d(axis_angle_to_rotmat(torch.as_tensor(axis * np.radians(170)))
                       @ sixd_to_rotmat(torch.as_tensor(still[0, -1]))).numpy()[None]
    start = rotmat_to_6d(axis_angle_to_rotmat(torch.as_tensor(np.array([0.0, 0.0, 1.0]) * np.radians(20)))
                         @ sixd_to_rotmat(torch.as_tensor(still[0, 0]))).numpy()[None]
    out = geodesic_ramp(still, start, end)
    assert _angle_between(out[0, 0], start[0]) < 1e-4 and _angle_between(out[0, -1], end[0]) < 1e-4
    steps = np.degrees(turn_angles(out[0]))
    # 170° and 20° spread over 59 steps: no step much above their sum's even share (a linear 6D ramp
    # passes near a degenerate matrix at a half turn and turns most of the way in a few frames)
    assert steps.max() < 1.3 * (170 + 20) / (m - 1)


def test_a_spin_in_one_frame_becomes_a_slow_turn_and_the_rest_is_kept() -> None:
    m = 80
    yaw = np.radians(np.linspace(0, 40, m))
    yaw[40:] += np.radians(140)  # the heading jumps 140° between frames 39 and 40
    orient = np.stack([_sixd(np.array([[0.0, 0.0, y]]))[0] for y in yaw])
    out = limit_root_turn(orient)
    steps = np.degrees(turn_angles(out))
    assert steps.max() <= MAX_ROOT_TURN_DEG
    assert steps[35:45].max() <= REPAIR_TURN_DEG + 1e-6
    changed = np.flatnonzero(_angle_between(out, orient) > 1e-6)
    # only a window around the jump changed, as wide as the turn needs at the repair pace
    assert changed.min() > 20 and changed.max() < 60
    assert len(changed) >= 140 / REPAIR_TURN_DEG - 2
    np.testing.assert_allclose(out[:15], orient[:15], atol=1e-12)
    np.testing.assert_allclose(out[-15:], orient[-15:], atol=1e-12)


def test_turns_a_person_can_make_are_left_alone() -> None:
    yaw = np.radians(np.cumsum(np.full(50, 9.0)))  # a fast walking turn, 9° a frame
    orient = np.stack([_sixd(np.array([[0.0, 0.0, y]]))[0] for y in yaw])
    np.testing.assert_array_equal(limit_root_turn(orient), orient)


def test_heading_and_rest_can_swap_without_the_root_turning() -> None:
    """Why the split is not smoothed: the heading of `split_heading` (the yaw of the body's left axis) is
    ill-defined for a body on its side, so a root turn of a few degrees can move it by far more — a yaw
    jump is no evidence of a spin, and smoothing yaw and rest apart makes one."""
    rot = lambda axis, deg: axis_angle_to_rotmat(torch.as_tensor(np.array(axis, float) * np.radians(deg)))  # noqa: E731
    on_side = torch.stack([rot([0, 1, 0], 88.0), rot([0, 0, 1], 2.0) @ rot([0, 1, 0], 91.0)])
    orient = rotmat_to_6d(on_side).numpy()
    yaw, canonical = split_heading(torch.as_tensor(orient, dtype=torch.float64))
    assert np.degrees(turn_angles(orient)).max() < 4.0
    assert abs(np.degrees(np.angle(np.exp(1j * float(yaw[1] - yaw[0]))))) > 90.0
    np.testing.assert_allclose(with_heading(canonical, yaw).numpy(), orient, atol=1e-9)
    # the two halves blended apart (what the completion did) are not the blended rotation
    half = with_heading(0.5 * (canonical[:1] + canonical[1:]), 0.5 * (yaw[:1] + yaw[1:])).numpy()
    assert min(_angle_between(half[0], orient[0]), _angle_between(half[0], orient[1])) > 20.0
