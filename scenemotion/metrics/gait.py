"""Gait statistics of walking: cadence, step length, stance, swing height, pelvis bob and sway, from joints.

Pure numpy. The input is world joint positions `(T, J, 3)` of one contiguous walking segment (z up,
metres) with the joint names; only the pelvis ("root") and the ankles ("foot.L", "foot.R") are read.
`gait_stats` gives one `GaitStats` per segment with its strides (`StrideStats`), `motion_gait_stats` the
statistics of every walking run of a labelled motion, `summarize_gait` the medians over many segments.

Definitions (thresholds are module constants and keyword arguments):

- walking direction: the horizontal velocity of the pelvis averaged over `DIRECTION_WINDOW_S` (about a
  stride, which removes the lateral sway), normalised. Walking speed: the mean norm of that velocity from
  the first to the last heel strike (the frames the cadence counts), over the whole segment without two
  strikes.
- forward offset of an ankle: (ankle − pelvis) · walking direction, horizontal. It swings between the foot
  ahead of the pelvis (as it lands) and behind it (as it leaves the floor).
- heel strike: a maximum of the forward offset — the largest within ± `STRIKE_WINDOW_S` and standing out
  by at least `STRIKE_PROMINENCE_LEGS` leg lengths (or `STRIKE_PROMINENCE_M` without a leg length) above
  the lower of the two minima beside it (scipy's peak prominence). A maximum at a segment end that has not
  come down again is no strike. A step runs from a heel strike to the next of the other foot, a stride
  from a heel strike to the next of the same foot.
- floor-contact level of an ankle: the `CONTACT_PERCENTILE`-th percentile of its height within
  ± `CONTACT_WINDOW_S` (per foot, so uneven retargets, a slope or drift do not matter; every such
  window holds a stance of that foot at any walking cadence).
- planted: ankle height within `planted_height_m` (2 cm) of its floor-contact level AND ankle speed below
  `planted_speed_mps` (0.25 m/s, a quarter of a typical walking speed; the swing ankle moves at 1–4 m/s,
  a flat stance foot at 0–0.15 m/s in mocap noise). Stance ratio: the share of segment frames a foot is
  planted, averaged over both feet. This is the *flat-foot* part of stance: the ankle rises as soon as the
  heel does, so real walking gives about 0.3–0.45 here although the foot touches the floor for ~60 % of
  the gait cycle (heel strike to toe off).
- mid-stance: the first frame after a heel strike at which that foot's forward offset crosses zero (the
  ankle passes under the pelvis); mid-stance ankle speed is the 3D ankle speed there (linearly
  interpolated between the two frames), the stance skate — 0 for a planted foot.
- step length: the horizontal distance between the ankles at two successive heel strikes of alternate
  feet, along the walking direction between them; divided by the leg length when one is given.
- swing height: per stride of a foot, the peak of ankle height above its floor-contact level.
- pelvis bob: per stride, peak-to-peak of the pelvis height after removing the straight line between the
  stride's end heights. Lateral sway: per stride, peak-to-peak of the pelvis offset across the walking
  direction from its path averaged over one stride (the median stride duration), less that offset's own
  average over a stride (on a curve the averaged path cuts the corner; a sway of one cycle per stride
  averages out, the corner offset does not).
- cadence: steps per minute, (heel strikes − 1) / time from the first to the last strike; stride-time
  variability: coefficient of variation (std / mean, ddof 1) of the stride durations of both feet.
- left/right alternation: Pearson correlation of the two ankles' forward offsets over the segment;
  −1 when the feet alternate perfectly, +1 when they move together.

Statistics that cannot be told from a segment (too few strikes or strides) are NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numba
import numpy as np

from scenemotion.metrics.diversity import MetricInputError

PELVIS = "root"
ANKLES = {"L": "foot.L", "R": "foot.R"}
HIPS = {"L": "upperleg01.L", "R": "upperleg01.R"}
KNEES = {"L": "lowerleg01.L", "R": "lowerleg01.R"}

WALK_ACTION = "walk"
MIN_SEGMENT_S = 1.5  #: walking runs shorter than this are not measured (about one stride)
PLANTED_HEIGHT_M = 0.02  #: planted: ankle within this of its floor-contact level ...
PLANTED_SPEED_MPS = 0.25  #: ... and slower than this
CONTACT_PERCENTILE = 10.0  #: floor-contact level: this percentile of the ankle height ...
CONTACT_WINDOW_S = 1.0  #: ... within ± this many seconds
DIRECTION_WINDOW_S = 1.0  #: the pelvis velocity is averaged over this window for the walking direction
STRIKE_WINDOW_S = 0.25  #: a heel strike is the largest forward offset within ± this (strides last > 0.5 s)
STRIKE_PROMINENCE_LEGS = 0.1  #: ... standing out by this many leg lengths above its neighbouring minima
STRIKE_PROMINENCE_M = 0.08  #: ... or by this many metres when no leg length is given


@dataclass(frozen=True)
class StepStats:
    """One step: from a heel strike of one foot (`start`, frame) to the next heel strike, of the other foot
    (`stop`); `foot` is the foot that swings during it and lands at `stop`."""

    foot: str  #: "L" or "R"
    start: int
    stop: int
    duration_s: float
    length_m: float  #: ankle to ankle at the two heel strikes, along the walking direction
    swing_height_m: float  #: peak height of the swinging ankle above its floor-contact level
    mid_stance_speed_mps: float  #: stance ankle speed as it passes under the pelvis (NaN if it does not)
    pelvis_bob_m: float  #: peak-to-peak pelvis height over the step (end-to-end trend removed)


@dataclass(frozen=True)
class StrideStats:
    """One stride: heel strike `start` to the next heel strike `stop` of the same `foot` (frames)."""

    foot: str
    start: int
    stop: int
    duration_s: float
    length_m: float  #: horizontal ankle displacement between the two heel strikes
    pelvis_bob_m: float  #: peak-to-peak pelvis height over the stride (end-to-end trend removed)
    lateral_sway_m: float  #: peak-to-peak pelvis offset across the walking direction


@dataclass(frozen=True)
class GaitStats:
    """Gait statistics of one walking segment; per-step and per-stride values are medians over its steps / strides."""

    start: int  #: first frame of the segment in the motion it came from
    frames: int
    duration_s: float
    speed_mps: float
    cadence_spm: float  #: steps per minute
    step_length_m: float
    step_length_legs: float  #: step length / leg length (NaN without a leg length)
    stance_ratio: float  #: share of frames a foot is planted, mean of both feet
    mid_stance_speed_mps: float
    swing_height_m: float
    alternation: float  #: correlation of the two forward offsets: −1 alternating, +1 together
    stride_time_cv: float
    pelvis_bob_m: float
    lateral_sway_m: float
    stance_ankle_height_m: float  #: median planted ankle height above `floor_z` (NaN without a floor)
    n_steps: int
    n_strides: int
    steps: tuple[StepStats, ...] = ()
    strides: tuple[StrideStats, ...] = ()

    def as_dict(self) -> dict[str, float]:
        """The scalar fields (no steps or strides)."""
        d = asdict(self)
        d.pop("steps"), d.pop("strides")
        return d


#: the scalar statistics `summarize_gait` takes medians of
SUMMARY_FIELDS = tuple(f.name for f in fields(GaitStats) if f.name not in ("start", "frames", "steps", "strides"))


def leg_length_m(joint_names: Sequence[str], rest_joints: np.ndarray, side: str = "L") -> float:
    """Hip ("upperleg01") to knee ("lowerleg01") plus knee to ankle ("foot") of the rest joints `(J, 3)` (m)."""
    names = list(joint_names)
    j = np.asarray(rest_joints, dtype=np.float64)
    hip, knee, ankle = (j[names.index(n[side])] for n in (HIPS, KNEES, ANKLES))
    return float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))


def walking_segments(frame_actions: Sequence[str] | np.ndarray, min_frames: int,
                     action: str = WALK_ACTION) -> list[tuple[int, int]]:
    """(start, stop) frame ranges of every run of `action` in `frame_actions (T,)` at least `min_frames` long."""
    walking = np.asarray(frame_actions).astype(str) == action
    if not walking.any():
        return []
    edges = np.flatnonzero(np.diff(walking.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [len(walking)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if walking[a] and b - a >= max(1, min_frames)]


STEADY_SPEED_MPS = 0.3  #: steady walking: the pelvis moves at least this fast (averaged over STEADY_WINDOW_S) ...
STEADY_WINDOW_S = 0.5
STEADY_HEIGHT = 0.85  #: ... at least this share of the body's standing pelvis height above the floor


def steady_walking(joints: np.ndarray, frame_actions: Sequence[str] | np.ndarray, joint_names: Sequence[str],
                   fps: float, floor_z: float, pelvis_height_m: float, action: str = WALK_ACTION) -> np.ndarray:
    """Labels `(T,)`: `action` where a frame labelled `action` is also steady walking — the pelvis upright
    (`STEADY_HEIGHT` of its standing height above `floor_z`) and moving (`STEADY_SPEED_MPS` over
    `STEADY_WINDOW_S`) — and "other" elsewhere. A synthesized motion labels everything between two
    anchors `walk`, getting up and sitting down included; mocap and corpus walks are walking only, so
    their statistics are compared on this part of it."""
    x = np.asarray(joints, dtype=np.float64)
    labels = np.asarray(frame_actions).astype(str)
    if len(labels) != len(x):
        raise MetricInputError(f"frame_actions has {len(labels)} labels for {len(x)} frames")
    pelvis = x[:, list(joint_names).index(PELVIS)]
    if len(x) < 2:
        return np.where(labels == action, "other", labels)
    velocity = np.gradient(pelvis[:, :2], axis=0) * fps
    speed = np.linalg.norm(_moving_average(velocity, int(round(STEADY_WINDOW_S * fps))), axis=1)
    upright = pelvis[:, 2] - floor_z >= STEADY_HEIGHT * pelvis_height_m
    steady = (labels == action) & upright & (speed >= STEADY_SPEED_MPS)
    return np.where(steady, action, np.where(labels == action, "other", labels))


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over `width` frames along axis 0, edges padded with the edge values."""
    width = max(1, int(width))
    if width == 1 or len(x) < 2:
        return x.copy()
    lo, hi = width // 2, width - 1 - width // 2
    pad = [(lo, hi)] + [(0, 0)] * (x.ndim - 1)
    c = np.cumsum(np.pad(x, pad, mode="edge"), axis=0)
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), c], axis=0)
    return (c[width:] - c[:-width]) / width


def _running_percentile(x: np.ndarray, half: int, q: float) -> np.ndarray:
    """The `q`-th percentile of `x (T,)` within ± `half` frames of each frame (windows shrink at the ends; NaN
    values are left out, an all-NaN window gives NaN): numpy's linear percentile, one compiled loop (numpy's
    nanpercentile goes row by row in Python)."""
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    out = np.empty(len(x))
    _window_percentile(x, max(0, min(int(half), len(x) - 1)), float(q) / 100.0, out)
    return out


@numba.njit(cache=True)
def _window_percentile(x, half, quantile, out):
    n = len(x)
    buf = np.empty(2 * half + 1)
    for t in range(n):
        m = 0
        for s in range(max(0, t - half), min(n, t + half + 1)):
            if not np.isnan(x[s]):
                buf[m] = x[s]
                m += 1
        if m == 0:
            out[t] = np.nan
            continue
        w = np.sort(buf[:m])
        at = quantile * (m - 1)
        lo = int(np.floor(at))
        hi = min(lo + 1, m - 1)
        g = at - lo
        d = w[hi] - w[lo]
        out[t] = w[hi] - d * (1.0 - g) if g >= 0.5 else w[lo] + d * g  # numpy's lerp, both halves


def _peaks(f: np.ndarray, half: int, prominence: float) -> np.ndarray:
    """Frames of maxima of `f (T,)`: largest within ± `half` frames, prominence at least `prominence`."""
    n = len(f)
    if n < 3:
        return np.zeros(0, dtype=int)
    padded = np.pad(f, half, mode="constant", constant_values=-np.inf)
    local_max = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).max(axis=1)
    cand = np.flatnonzero((f >= local_max) & (np.arange(n) > 0) & (np.arange(n) < n - 1))
    # plateaus: keep the first frame of each run of equal candidates
    if len(cand) > 1:
        keep = np.concatenate([[True], ~((np.diff(cand) == 1) & (f[cand[1:]] == f[cand[:-1]]))])
        cand = cand[keep]
    for _ in range(2):  # prominence against the minima between neighbouring candidates (and the ends)
        if not len(cand):
            break
        bounds = np.concatenate([[0], cand, [n - 1]])
        left = np.array([f[bounds[k]:bounds[k + 1] + 1].min() for k in range(len(cand))])
        right = np.array([f[bounds[k + 1]:bounds[k + 2] + 1].min() for k in range(len(cand))])
        cand = cand[f[cand] - np.maximum(left, right) >= prominence]
    return cand


def _nanmedian(values: Sequence[float]) -> float:
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else math.nan


def _peak_to_peak_detrended(y: np.ndarray) -> float:
    """Peak-to-peak of `y (n,)` after subtracting the straight line between its end values."""
    if len(y) < 3:
        return math.nan
    line = np.linspace(y[0], y[-1], len(y))
    return float(np.ptp(y - line))


def gait_stats(joints: np.ndarray, joint_names: Sequence[str], fps: float, floor_z: float | None = None,
               leg_length: float | None = None, *, start: int = 0,
               planted_height_m: float = PLANTED_HEIGHT_M, planted_speed_mps: float = PLANTED_SPEED_MPS) -> GaitStats:
    """Gait statistics of one contiguous walking segment `joints (T, J, 3)` at `fps` (module docstring).

    `floor_z` (optional) only adds `stance_ankle_height_m`; `leg_length` (m, e.g. `leg_length_m` of the rest
    joints) adds `step_length_legs` and scales the heel-strike prominence. `start` is recorded as is.
    """
    x = np.asarray(joints, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 3 or len(x) < 2:
        raise MetricInputError(f"joints must be (T >= 2, J, 3), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise MetricInputError("joints hold NaN or inf; fix the motion first")
    if fps <= 0:
        raise MetricInputError(f"fps must be positive, got {fps}")
    names = list(joint_names)
    missing = [n for n in (PELVIS, *ANKLES.values()) if n not in names]
    if missing or len(names) != x.shape[1]:
        raise MetricInputError(f"joint_names must name the {x.shape[1]} joints and include {missing or 'all needed'}")
    T = len(x)
    pelvis = x[:, names.index(PELVIS)]
    ankle = {s: x[:, names.index(n)] for s, n in ANKLES.items()}

    # walking direction and speed from the pelvis velocity averaged over about a stride
    vel = np.gradient(pelvis[:, :2], axis=0) * fps
    smooth_vel = _moving_average(vel, int(round(DIRECTION_WINDOW_S * fps)))
    speed_h = np.linalg.norm(smooth_vel, axis=1)
    direction = smooth_vel / np.maximum(speed_h[:, None], 1e-9)
    lateral_dir = np.column_stack([-direction[:, 1], direction[:, 0]])

    forward = {s: ((ankle[s][:, :2] - pelvis[:, :2]) * direction).sum(axis=1) for s in "LR"}
    prom = STRIKE_PROMINENCE_LEGS * leg_length if leg_length else STRIKE_PROMINENCE_M
    half = max(1, int(round(STRIKE_WINDOW_S * fps)))
    strikes = {s: _peaks(_moving_average(forward[s], 3), half, prom) for s in "LR"}

    # planted frames, per foot
    level, planted, ankle_speed = {}, {}, {}
    for s in "LR":
        z = ankle[s][:, 2]
        level[s] = _running_percentile(z, int(round(CONTACT_WINDOW_S * fps)), CONTACT_PERCENTILE)
        ankle_speed[s] = np.linalg.norm(np.gradient(ankle[s], axis=0), axis=1) * fps
        planted[s] = (z - level[s] <= planted_height_m) & (ankle_speed[s] < planted_speed_mps)
    stance_ratio = float(np.mean([planted[s].mean() for s in "LR"]))
    stance_height = math.nan
    if floor_z is not None:
        heights = np.concatenate([ankle[s][planted[s], 2] - floor_z for s in "LR"])
        stance_height = float(np.median(heights)) if len(heights) else math.nan

    # steps: successive strikes of alternate feet (the swing foot lands at the end; the other is in stance)
    events = sorted([(int(t), side) for side in "LR" for t in strikes[side]])
    steps = []
    for (t0, s0), (t1, s1) in zip(events[:-1], events[1:]):
        if s0 == s1:  # a strike of the other foot was missed: no step to measure
            continue
        d = direction[(t0 + t1) // 2]
        f = forward[s0][t0:t1 + 1]
        cross = np.flatnonzero((f[:-1] >= 0) & (f[1:] < 0))
        mid = math.nan
        if len(cross):
            k = int(cross[0])
            w = f[k] / (f[k] - f[k + 1])
            mid = float((1 - w) * ankle_speed[s0][t0 + k] + w * ankle_speed[s0][t0 + k + 1])
        steps.append(StepStats(
            foot=s1, start=t0, stop=t1, duration_s=(t1 - t0) / fps,
            length_m=abs(float(((ankle[s1][t1, :2] - ankle[s0][t0, :2]) * d).sum())),
            swing_height_m=float((ankle[s1][t0:t1 + 1, 2] - level[s1][t0:t1 + 1]).max()),
            mid_stance_speed_mps=mid, pelvis_bob_m=_peak_to_peak_detrended(pelvis[t0:t1 + 1, 2])))
    span = (events[-1][0] - events[0][0]) / fps if events else 0.0
    # walking speed over the same frames as the cadence (first to last heel strike), else the whole segment
    speed = float(speed_h[events[0][0]:events[-1][0] + 1].mean() if span > 0 else speed_h.mean())
    cadence = 60.0 * (len(events) - 1) / span if len(events) >= 2 and span > 0 else math.nan

    # strides: successive strikes of the same foot; sway against the pelvis path averaged over one stride
    pairs = sorted((int(a), int(b), side) for side in "LR" for a, b in zip(strikes[side][:-1], strikes[side][1:]))
    if pairs:
        width = int(np.median([b - a for a, b, _ in pairs]))
    elif steps:
        width = int(2 * np.median([r.stop - r.start for r in steps]))
    else:
        width = int(round(DIRECTION_WINDOW_S * fps))
    centre = _moving_average(pelvis[:, :2], width)
    lateral = ((pelvis[:, :2] - centre) * lateral_dir).sum(axis=1)
    lateral = lateral - _moving_average(lateral, width)  # on a curve the average path cuts the corner: drop that
    strides = tuple(StrideStats(
        foot=side, start=a, stop=b, duration_s=(b - a) / fps,
        length_m=float(np.linalg.norm(ankle[side][b, :2] - ankle[side][a, :2])),
        pelvis_bob_m=_peak_to_peak_detrended(pelvis[a:b + 1, 2]), lateral_sway_m=float(np.ptp(lateral[a:b + 1])))
        for a, b, side in pairs)
    durations = np.array([r.duration_s for r in strides])
    cv = float(durations.std(ddof=1) / durations.mean()) if len(durations) >= 3 else math.nan

    fl, fr = forward["L"] - forward["L"].mean(), forward["R"] - forward["R"].mean()
    denom = float(np.sqrt((fl ** 2).sum() * (fr ** 2).sum()))
    alternation = float((fl * fr).sum() / denom) if denom > 1e-12 else math.nan
    step_m = _nanmedian(r.length_m for r in steps)
    return GaitStats(
        start=int(start), frames=T, duration_s=T / fps, speed_mps=speed, cadence_spm=float(cadence),
        step_length_m=step_m, step_length_legs=step_m / leg_length if leg_length else math.nan,
        stance_ratio=stance_ratio, mid_stance_speed_mps=_nanmedian(r.mid_stance_speed_mps for r in steps),
        swing_height_m=_nanmedian(r.swing_height_m for r in steps), alternation=alternation,
        stride_time_cv=cv, pelvis_bob_m=_nanmedian(r.pelvis_bob_m for r in steps),
        lateral_sway_m=_nanmedian(r.lateral_sway_m for r in strides), stance_ankle_height_m=stance_height,
        n_steps=len(steps), n_strides=len(strides), steps=tuple(steps), strides=strides)


def motion_gait_stats(joints: np.ndarray, frame_actions: Sequence[str] | np.ndarray, joint_names: Sequence[str],
                      fps: float, floor_z: float | None = None, leg_length: float | None = None,
                      min_seconds: float = MIN_SEGMENT_S, action: str = WALK_ACTION, **thresholds) -> list[GaitStats]:
    """`gait_stats` of every run of `action` at least `min_seconds` long in a motion `joints (T, J, 3)` labelled
    per frame by `frame_actions (T,)`; `start` of each is its first frame in the motion."""
    x = np.asarray(joints)
    labels = np.asarray(frame_actions).astype(str)
    if len(labels) != len(x):
        raise MetricInputError(f"frame_actions has {len(labels)} labels for {len(x)} frames")
    return [gait_stats(x[a:b], joint_names, fps, floor_z, leg_length, start=a, **thresholds)
            for a, b in walking_segments(labels, int(math.ceil(min_seconds * fps)), action)]


def summarize_gait(stats: Sequence[GaitStats]) -> dict[str, float]:
    """Median over segments of each scalar statistic (NaNs ignored), plus `segments`, `seconds`, `strides`."""
    out = {name: _nanmedian(getattr(s, name) for s in stats) for name in SUMMARY_FIELDS}
    out["segments"] = float(len(stats))
    out["seconds"] = float(sum(s.duration_s for s in stats))
    out["strides"] = float(sum(s.n_strides for s in stats))
    return out


__all__ = ["GaitStats", "StepStats", "StrideStats", "gait_stats", "leg_length_m", "motion_gait_stats", "summarize_gait",
           "walking_segments", "steady_walking", "SUMMARY_FIELDS", "PLANTED_HEIGHT_M", "PLANTED_SPEED_MPS",
           "MIN_SEGMENT_S"]
