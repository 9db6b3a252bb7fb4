"""Gait statistics (scenemotion.metrics.gait) on analytic walks with known answers, and on the procedural gait.

The analytic walk is driven by a gait phase (strides): the pelvis goes forward two steps per stride, bobs
once per step and sways once per stride; each ankle stands still on its footstep for the stance share of
the stride, then swings to the next footstep (smoothstep forward, a sine arc up). Heel strikes fall on
whole frames, so cadence, step length, stride times and the rest are known exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenemotion.metrics.diversity import MetricInputError
from scenemotion.metrics.gait import gait_stats, leg_length_m, motion_gait_stats, summarize_gait, walking_segments

NAMES = ("root", "foot.L", "foot.R", "head")
FPS = 30.0
LEG = 0.9
FLOOR = 0.25  #: a floor that is not at z = 0
ANKLE_H = 0.08


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def analytic_walk(strides_s=(1.2,) * 9, step=0.6, swing=0.4, lift=0.15, bob=0.02, sway=0.03, together=False):
    """Joints (T, 4, 3) of a walk along +x. `strides_s`: the duration of each stride (s); the left heel strikes
    at the start of each, the right half a stride later (or with the left, `together`)."""
    edges = np.concatenate([[0.0], np.cumsum(strides_s)])
    t = np.arange(int(round(edges[-1] * FPS)) + 1) / FPS
    phase = np.interp(t, edges, np.arange(len(edges)))  # strides walked, piecewise linear in time
    pelvis = np.column_stack([2 * step * phase, 0.5 * sway * np.sin(2 * np.pi * phase),
                              FLOOR + 0.95 + 0.5 * bob * np.cos(4 * np.pi * phase)])
    joints = np.zeros((len(t), 4, 3))
    joints[:, 0] = pelvis
    joints[:, 3] = pelvis + [0, 0, 0.6]
    for j, (offset, side) in enumerate(((0.0, 1.0), (0.0 if together else 0.5, -1.0)), start=1):
        p = phase - offset  # this foot's strides since its first heel strike
        k = np.floor(p)
        within = p - k
        ahead = (1 - swing) * step  # the foot lands this far ahead of the pelvis: stance is centred under it
        land = 2 * step * (k + offset) + ahead  # where the current stance foot stands
        u = (within - (1 - swing)) / swing  # swing progress in the last `swing` of the stride
        x = np.where(within < 1 - swing, land, land + 2 * step * _smoothstep(u))
        z = np.where(within < 1 - swing, 0.0, lift * np.sin(np.pi * np.clip(u, 0, 1)))
        joints[:, j] = np.column_stack([x, np.full_like(x, 0.1 * side), FLOOR + ANKLE_H + z])
    return joints


def test_an_analytic_walk_gives_its_known_statistics():
    g = gait_stats(analytic_walk(), NAMES, FPS, floor_z=FLOOR, leg_length=LEG)
    assert g.speed_mps == pytest.approx(1.0, abs=0.01)
    assert g.cadence_spm == pytest.approx(100.0, abs=0.5)  # two 0.6 m steps per 1.2 s
    assert g.step_length_m == pytest.approx(0.6, abs=0.005)
    assert g.step_length_legs == pytest.approx(0.6 / LEG, abs=0.01)
    assert g.swing_height_m == pytest.approx(0.15, abs=0.003)
    assert g.stance_ratio == pytest.approx(0.6, abs=0.05)
    assert g.mid_stance_speed_mps == pytest.approx(0.0, abs=1e-6)
    assert g.stride_time_cv == pytest.approx(0.0, abs=1e-9)
    assert g.pelvis_bob_m == pytest.approx(0.02, abs=0.002)
    assert g.lateral_sway_m == pytest.approx(0.03, abs=0.004)
    assert g.stance_ankle_height_m == pytest.approx(ANKLE_H, abs=1e-6)
    assert g.alternation < -0.8
    assert g.n_steps >= 15 and g.n_strides >= 14
    assert all(r.foot != s.foot for r, s in zip(g.steps[:-1], g.steps[1:]))  # steps alternate feet
    assert np.allclose([r.duration_s for r in g.strides], 1.2)


def test_step_length_and_swing_height_follow_the_walk():
    short = gait_stats(analytic_walk(step=0.45, lift=0.06), NAMES, FPS, leg_length=LEG)
    assert short.step_length_m == pytest.approx(0.45, abs=0.005)
    assert short.swing_height_m == pytest.approx(0.06, abs=0.002)
    assert short.cadence_spm == pytest.approx(100.0, abs=0.5)  # same stride time, slower walk
    assert short.speed_mps == pytest.approx(0.75, abs=0.01)


def bend(joints, radius=1.5, start=3.0, stop=6.0):
    """The walk along +x laid onto a path that is straight, turns left on a `radius` arc from arc length `start`
    to `stop`, then goes straight again (y stays the offset to the left of the path)."""
    s = np.linspace(0.0, joints[..., 0].max() + 1.0, 4000)
    curvature = np.where((s > start) & (s < stop), 1.0 / radius, 0.0)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (curvature[1:] + curvature[:-1]) * np.diff(s))])
    path = np.column_stack([np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * np.diff(s))]),
                            np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * np.diff(s))])])
    x, y = joints[..., 0], joints[..., 1]
    h = np.interp(x, s, heading)
    out = joints.copy()
    out[..., 0] = np.interp(x, s, path[:, 0]) - y * np.sin(h)
    out[..., 1] = np.interp(x, s, path[:, 1]) + y * np.cos(h)
    return out


def test_lateral_sway_is_measured_across_the_walking_direction_also_round_a_corner():
    for sway in (0.0, 0.03):
        g = gait_stats(bend(analytic_walk(sway=sway)), NAMES, FPS, leg_length=LEG)
        assert g.lateral_sway_m == pytest.approx(sway, abs=0.006), sway
        # strides at the corner too: the path averaged over a stride cuts the corner, which is not sway
        assert max(r.lateral_sway_m for r in g.strides) < sway + 0.02
        assert g.cadence_spm == pytest.approx(100.0, abs=0.5) and g.mid_stance_speed_mps < 1e-6


def test_a_shorter_stance_gives_a_lower_stance_ratio():
    g = gait_stats(analytic_walk(swing=0.6), NAMES, FPS, leg_length=LEG)
    assert g.stance_ratio == pytest.approx(0.4, abs=0.05)


def test_irregular_strides_give_their_coefficient_of_variation():
    durations = (1.0, 1.4) * 5
    g = gait_stats(analytic_walk(strides_s=durations), NAMES, FPS, leg_length=LEG)
    # left strides are the given ones; right strides (half a stride later) average two neighbours
    measured = sorted(r.duration_s for r in g.strides)
    assert measured[0] == pytest.approx(1.0, abs=0.04) and measured[-1] == pytest.approx(1.4, abs=0.04)
    left = [r.duration_s for r in g.strides if r.foot == "L"]
    right = [r.duration_s for r in g.strides if r.foot == "R"]
    assert np.allclose(right, 1.2, atol=0.04) and set(np.round(left, 1)) == {1.0, 1.4}
    expected = np.std(left + right, ddof=1) / np.mean(left + right)
    assert g.stride_time_cv == pytest.approx(expected, rel=1e-6) and g.stride_time_cv > 0.1


def test_a_gliding_foot_has_a_large_mid_stance_speed_and_no_stance():
    joints = analytic_walk()
    pelvis = joints[:, 0]
    phase = pelvis[:, 0] / 1.2  # strides
    for j, shift in ((1, 0.0), (2, 0.5)):  # feet stay on the floor, gliding along with the pelvis
        joints[:, j, 0] = pelvis[:, 0] + 0.06 * np.sin(2 * np.pi * (phase - shift))
        joints[:, j, 2] = FLOOR + ANKLE_H
    g = gait_stats(joints, NAMES, FPS, leg_length=LEG)
    assert g.stance_ratio < 0.02
    assert g.mid_stance_speed_mps > 0.5  # 1 m/s less the 0.06 x 2 pi / 1.2 s backward swing relative to the pelvis
    assert g.alternation < -0.99  # sinusoids half a stride apart


def test_alternation_is_minus_one_for_alternating_feet_and_plus_one_for_feet_together():
    apart = gait_stats(analytic_walk(swing=0.5), NAMES, FPS, leg_length=LEG)
    together = gait_stats(analytic_walk(together=True), NAMES, FPS, leg_length=LEG)
    assert apart.alternation < -0.9
    assert together.alternation > 0.99


def test_a_segment_too_short_to_tell_gives_nan_not_an_error():
    g = gait_stats(analytic_walk()[:20], NAMES, FPS, leg_length=LEG)
    assert math.isnan(g.cadence_spm) and math.isnan(g.step_length_m) and math.isnan(g.swing_height_m)
    assert g.n_steps == 0 and g.frames == 20
    assert math.isnan(gait_stats(analytic_walk(), NAMES, FPS).step_length_legs)  # no leg length given


def test_bad_input_is_refused():
    with pytest.raises(MetricInputError):
        gait_stats(np.zeros((10, 3)), NAMES, FPS)
    with pytest.raises(MetricInputError):
        gait_stats(analytic_walk()[:, :3], ("root", "foot.L", "head"), FPS)
    with pytest.raises(MetricInputError):
        motion_gait_stats(analytic_walk(), ["walk"] * 3, NAMES, FPS)


def test_walking_segments_and_motion_statistics_take_only_long_enough_walk_runs():
    labels = np.array(["stand"] * 20 + ["walk"] * 60 + ["sit"] * 10 + ["walk"] * 30 + ["walk"] * 0)
    assert walking_segments(labels, 45) == [(20, 80)]
    assert walking_segments(labels, 30) == [(20, 80), (90, 120)]
    assert walking_segments(np.array(["stand"] * 5), 1) == []
    joints = analytic_walk()
    labels = np.array(["stand"] * 30 + ["walk"] * (len(joints) - 60) + ["walk"] * 0 + ["stand"] * 30)
    labels[100:110] = "turn"  # splits the walk in two runs, both long enough
    stats = motion_gait_stats(joints, labels, NAMES, FPS, leg_length=LEG)
    assert [(s.start, s.frames) for s in stats] == [(30, 70), (110, len(joints) - 140)]
    assert stats[1].step_length_m == pytest.approx(0.6, abs=0.005)
    summary = summarize_gait(stats)
    assert summary["segments"] == 2 and summary["seconds"] == pytest.approx((len(joints) - 70) / FPS)
    assert summary["step_length_m"] == pytest.approx(0.6, abs=0.005)


def test_leg_length_is_hip_to_knee_to_ankle_of_the_rest_joints(body):
    from scenemotion.datasets.corpus.gait import RigGeometry, leg_length

    rest = body.rest_joints.double().numpy()
    leg = leg_length_m(body.joint_names, rest)
    assert 0.8 < leg < 1.0
    assert leg == pytest.approx(leg_length(RigGeometry.from_joints(tuple(body.joint_names), rest), "L"))
    assert leg == pytest.approx(leg_length_m(body.joint_names, rest, side="R"))


def test_the_procedural_walk_has_planted_stance_feet_and_walking_statistics_of_people(body):
    """A straight 5 m procedural walk (default style, 1 m/s): the ranges are textbook walking with CMU subject 1's
    walking beside it (benchmarks/gait.py prints both)."""
    from scenemotion.datasets.corpus.gait import GaitStyle, RigGeometry, walk
    from scenemotion.datasets.corpus.placement import Poser

    poser = Poser(body)
    rig = RigGeometry.from_joints(poser.joint_names, poser.rest_joints)
    w = walk(np.array([[0.0, 0.0], [0.0, -5.0]]), 0.0, 0.0, poser.bone_names, rig, np.random.default_rng(0), FPS,
             GaitStyle())
    _, joints = poser.fk(w.local, w.root, w.transl)
    g = gait_stats(joints, poser.joint_names, FPS, floor_z=0.0, leg_length=leg_length_m(poser.joint_names,
                                                                                         poser.rest_joints))
    assert g.mid_stance_speed_mps < 0.01  # planted: no skate
    assert 0.35 < g.stance_ratio < 0.55  # foot flat, heel strike to heel off
    assert 0.6 < g.step_length_legs < 0.8 and 90 < g.cadence_spm < 110
    assert 0.11 < g.swing_height_m < 0.2  # the ankle rises with the heel, then swings
    assert 0.025 < g.pelvis_bob_m < 0.05 and 0.03 < g.lateral_sway_m < 0.07
    assert g.alternation < -0.7 and g.stride_time_cv < 0.05


def test_running_percentile_is_numpys_nanpercentile_of_each_shrinking_window():
    import warnings

    from scenemotion.metrics.gait import _running_percentile

    rng = np.random.default_rng(4)
    for trial in range(60):
        n, half = int(rng.integers(1, 200)), int(rng.integers(0, 40))
        x = rng.normal(size=n) * 10 ** rng.uniform(-3, 1)
        if trial % 3 == 0:
            x[rng.random(n) < 0.3] = np.nan
        if trial % 4 == 0:
            x = np.round(x, 1)  # ties
        h = min(half, n - 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window
            expected = np.array([np.nanpercentile(x[max(0, t - h):t + h + 1], 10.0) for t in range(n)])
        got = _running_percentile(x, half, 10.0)
        assert np.array_equal(np.isnan(got), np.isnan(expected))
        assert np.array_equal(got[~np.isnan(got)], expected[~np.isnan(expected)])
