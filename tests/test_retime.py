"""Retiming: where a vertex moves more than the limit between two frames, the motion gets more frames there."""

from __future__ import annotations

import numpy as np
import pytest

from scenemotion.body import load_body
from scenemotion.body.pose_code import identity_6d
from scenemotion.optimize.retime import frame_moves, map_frames, retime, slowdown, warp_times


@pytest.fixture(scope="module")
def body():
    return load_body("anny", "lowres")


def _still_pose(body, n: int) -> tuple[np.ndarray, np.ndarray]:
    pose = np.repeat(body.identity_pose(1).numpy(), n, 0).astype(np.float32)
    orient = np.repeat(identity_6d(1).numpy(), n, 0).astype(np.float32)
    return pose, orient


def test_a_stretch_twice_too_fast_gets_twice_the_frames_and_the_boundaries_stay_whole_frames() -> None:
    factor = np.ones(40)
    factor[10:20] = 2.0  # frames 10..20 must last twice as long
    times = warp_times(factor, np.array([0, 25, 40]))
    assert np.all(np.diff(times) > 0) and times[0] == 0 and times[-1] == 40
    # the second stretch (25..40) is untouched, the first (0..25) lasts 25 + 10 frames
    np.testing.assert_array_equal(times[-15:], np.arange(26, 41))
    assert len(times) == 41 + 10
    assert times[35] == 25.0  # the boundary frame is an output frame of its own, at its own time
    np.testing.assert_array_equal(map_frames([0, 25, 40], times), [0, 35, 50])
    # inside the slow stretch each output frame advances about half an input frame
    assert 0.4 < np.diff(times)[14:22].mean() < 0.6


def test_slowdown_is_at_least_what_each_frame_needs_and_one_far_from_it() -> None:
    moves = np.full(120, 0.05)
    moves[60] = 0.2
    k = slowdown(moves, 0.1)
    assert k[60] >= 2.0 and np.all(k >= np.maximum(moves / 0.1, 1.0))
    assert np.all(k[:30] == 1.0) and np.all(k[-30:] == 1.0)
    assert np.abs(np.diff(k)).max() < 0.5  # widened and smoothed, not a spike


def test_a_fast_stretch_is_slowed_to_the_limit_and_the_rest_and_the_anchors_are_kept(body) -> None:
    n = 90
    pose, orient = _still_pose(body, n)
    speed = np.full(n - 1, 0.03)
    speed[40:50] = 0.18  # the pelvis jumps ahead 18 cm a frame for ten frames
    transl = np.zeros((n, 3), np.float32)
    transl[1:, 0] = np.cumsum(speed)
    transl[:, 2] = 0.95
    anchors = np.array([0, 12, 89])
    p, o, t, times = retime(body, pose, orient, transl, anchors, 0.1)
    assert times is not None and len(t) > n + 8
    assert frame_moves(body, p, o, t).max() <= 0.1 + 1e-4
    new_anchors = map_frames(anchors, times)
    np.testing.assert_array_equal(t[new_anchors], transl[anchors])
    np.testing.assert_array_equal(t[:13], transl[:13])  # up to the anchor at 12, 4σ before the fast frames: kept
    np.testing.assert_array_equal(p[new_anchors], pose[anchors])


def test_a_slow_enough_motion_comes_back_as_it_is(body) -> None:
    n = 40
    pose, orient = _still_pose(body, n)
    transl = np.zeros((n, 3), np.float32)
    transl[:, 0] = np.linspace(0, 1.0, n)  # 2.6 cm a frame
    p, o, t, times = retime(body, pose, orient, transl, [0, n - 1], 0.1)
    assert times is None and p is pose and t is transl
    assert retime(body, pose, orient, transl * 10, [0, n - 1], 0.0)[3] is None  # 0 turns it off
