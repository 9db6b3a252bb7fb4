"""Gait statistics of walking: CMU mocap vs the procedural corpus (vs synthesized walks), medians per segment.

    .venv/bin/python benchmarks/gait.py [--corpus DIR | --rooms 3 --minutes 1.0 --seed 0 [--keep DIR]]
                                        [--motions DIR] [--min-seconds 1.5]

(a) CMU mocap: the `walk` runs of the retargeted clips (`scenemotion.datasets.mocap.load_cmu_clips`,
    Debian package assimp-testmodels); (b) the procedural corpus: its `walk` runs (source "procedural"),
    from `--corpus DIR` or a small corpus built into a temporary folder (or `--keep DIR`); (c) with
    `--motions DIR`, every `motion.npz` below DIR (keys joints (T, 38, 3), joint_names, frame_actions, fps;
    written by `scenemotion populate`). Statistics: `scenemotion.metrics.gait` (definitions there), the
    median over walking runs of at least `--min-seconds`. Ratios are to the mocap column.

"cadence @ mocap speed": cadence from a least-squares line of cadence on walking speed over the column's
runs of at least 3 steps (weighted by the square root of their steps), read at the mocap's median speed
(the corpus draws faster walks than CMU subject 1's; cadence rises with speed, so medians alone would
compare different speeds). Falls back to the median cadence with fewer than 3 such runs or a speed
spread under 0.1 m/s.

Thin evidence: CMU subject 1 walks slowly about a playground (clip 01_03, ~13 s of walking in 5 runs,
a handful of steps); the textbook column is the better guide where they disagree.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.metrics.gait import (
    GaitStats,
    leg_length_m,
    motion_gait_stats,
    summarize_gait,
)

# Textbook norms for comfortable adult walking, in this module's definitions (strings, shown as is):
# - speed 1.2-1.4 m/s: Perry & Burnfield, Gait Analysis (2nd ed., 2010): 1.37 m/s mean free speed of adults;
#   Oberg, Karsznia & Oberg, J Rehabil Res Dev 30 (1993) 210-223, "normal" speed of 20-59 year olds ~1.2-1.4 m/s.
#   Indoor walking in a room is slower (~1 m/s), with the cadence and step length lower to match.
# - cadence 100-120 steps/min (Perry & Burnfield: 113; Whittle, Gait Analysis: ~90-135 across adults).
# - step length 0.6-0.75 m (Perry & Burnfield: stride 1.41 m); a hip-to-ankle leg of an adult is ~0.85-0.9 m
#   (ours: 0.90 m), so ~0.7-0.85 leg lengths.
# - stance ratio: the foot touches the floor 60 % of the gait cycle (heel strike 0 %, foot flat ~10 %, heel
#   off ~30-40 %, toe off 60 %; Perry & Burnfield). Our "planted" needs the ankle within 2 cm of its stance
#   height and slower than 0.25 m/s: from a few % (the ankle barely moves in the roll onto the sole) to a
#   little after heel off (the ankle is 2 cm up after ~6 degrees of heel rise), so ~0.35-0.45 of the frames:
#   derived from those event timings, not a published number.
# - mid-stance ankle speed 0: a foot-flat stance foot does not move.
# - swing height: no standard norm for the ankle joint centre (minimum toe clearance is 1.9 +/- 0.5 cm at
#   mid-swing, Moosabhoy & Gard, Gait Posture 24 (2006) 493-501; the ankle peaks in early swing, with the
#   foot still pitched toes-down).
# - alternation -1 (the legs move in antiphase).
# - stride-time CV 1-3 % in healthy adults on straight walks (Hausdorff et al., J Appl Physiol 82 (1997) 262-269).
# - pelvis bob 3-5 cm peak-to-peak: Saunders, Inman & Eberhart, J Bone Joint Surg 35-A (1953) 543-558 (~5 cm
#   for the centre of mass), Perry & Burnfield (~4 cm). Lateral sway 3-5 cm peak-to-peak (Perry & Burnfield
#   ~4 cm), larger at slow speeds (Tesio & Rota, Front Neurol 10 (2019) 999).
TEXTBOOK = {
    "speed_mps": "1.2–1.4", "cadence_spm": "100–120", "cadence_at_mocap_speed": "—", "step_length_m": "0.6–0.75",
    "step_length_legs": "0.7–0.85", "stance_ratio": "0.35–0.45", "mid_stance_speed_mps": "0", "swing_height_m": "—",
    "alternation": "−1", "stride_time_cv": "0.01–0.03", "pelvis_bob_m": "0.03–0.05", "lateral_sway_m": "0.03–0.05",
}

ROWS = (
    ("speed_mps", "walking speed (m/s)", "{:.2f}"),
    ("cadence_spm", "cadence (steps/min)", "{:.0f}"),
    ("cadence_at_mocap_speed", "cadence @ mocap speed (steps/min)", "{:.0f}"),
    ("step_length_m", "step length (m)", "{:.2f}"),
    ("step_length_legs", "step length / leg length", "{:.2f}"),
    ("stance_ratio", "stance ratio (foot planted)", "{:.2f}"),
    ("mid_stance_speed_mps", "mid-stance ankle speed (m/s)", "{:.3f}"),
    ("swing_height_m", "swing height (m)", "{:.3f}"),
    ("alternation", "left/right alternation", "{:.2f}"),
    ("stride_time_cv", "stride-time CV", "{:.3f}"),
    ("pelvis_bob_m", "pelvis bob (m, p-p)", "{:.3f}"),
    ("lateral_sway_m", "lateral sway (m, p-p)", "{:.3f}"),
    ("stance_ankle_height_m", "stance ankle height above floor (m)", "{:.3f}"),
    ("segments", "walking runs", "{:.0f}"),
    ("seconds", "seconds of walking", "{:.0f}"),
    ("steps", "steps", "{:.0f}"),
)


def _runs(sequence_keys: np.ndarray, frames: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) rows of each contiguous run of one sequence (consecutive frame numbers)."""
    breaks = np.flatnonzero((sequence_keys[1:] != sequence_keys[:-1]) | (frames[1:] != frames[:-1] + 1)) + 1
    bounds = np.concatenate([[0], breaks, [len(frames)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def mocap_stats(body, names, leg, min_s) -> list[GaitStats]:
    from scenemotion.datasets.mocap import load_cmu_clips

    out = []
    for clip in load_cmu_clips(body=body):  # retargeted clips stand on z = 0
        out += motion_gait_stats(clip.joints, clip.labels, names, clip.fps, 0.0, leg, min_s)
    return out


def corpus_stats(folder: Path, names, leg, min_s) -> list[GaitStats]:
    from scenemotion.io.corpus import load_corpus

    corpus = load_corpus(folder)
    corpus = corpus.select(corpus.source == "procedural")
    fps = float(corpus.meta["fps"])
    if list(corpus.meta["joint_names"]) != list(names):
        raise SystemExit(f"{folder}: corpus joints are not the body's")
    keys = np.char.add(np.char.add(corpus.room_id.astype(str), "/"), corpus.sequence_id.astype(str))
    out = []
    for a, b in _runs(keys, corpus.frame):
        out += motion_gait_stats(corpus.joints[a:b], corpus.action[a:b], names, fps, None, leg, min_s)
    return out


def motions_stats(folder: Path, leg, min_s) -> list[GaitStats]:
    out = []
    for path in sorted(folder.rglob("motion.npz")):
        z = np.load(path, allow_pickle=False)
        out += motion_gait_stats(z["joints"], z["frame_actions"].astype(str), [str(n) for n in z["joint_names"]],
                                 float(z["fps"]), None, leg, min_s)
    return out


MIN_FIT_STEPS = 3  #: runs with fewer steps stay out of the cadence-on-speed line (a stop's last step is short)


def summary(stats: list[GaitStats], speed_ref: float | None) -> dict[str, float]:
    s = summarize_gait(stats)
    s["steps"] = float(sum(g.n_steps for g in stats))
    v = np.array([g.speed_mps for g in stats])
    c = np.array([g.cadence_spm for g in stats])
    n = np.array([g.n_steps for g in stats], dtype=np.float64)
    ok = np.isfinite(v) & np.isfinite(c) & (n >= MIN_FIT_STEPS)
    s["cadence_at_mocap_speed"] = s["cadence_spm"]
    if speed_ref is not None and ok.sum() >= 3 and np.ptp(v[ok]) >= 0.1:
        slope, intercept = np.polyfit(v[ok], c[ok], 1, w=np.sqrt(n[ok]))
        s["cadence_at_mocap_speed"] = float(intercept + slope * speed_ref)
    return s


def table(columns: dict[str, dict[str, float]]) -> str:
    names = list(columns)
    ref = columns.get("CMU mocap")
    head = ["statistic", "textbook"] + names + [f"{n} / mocap" for n in names if ref is not None and n != "CMU mocap"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, label, fmt in ROWS:
        cells = [label, TEXTBOOK.get(key, "")]
        for n in names:
            v = columns[n].get(key, math.nan)
            cells.append("—" if not np.isfinite(v) else fmt.format(v))
        if ref is not None:
            for n in names:
                if n == "CMU mocap":
                    continue
                a, b = columns[n].get(key, math.nan), ref.get(key, math.nan)
                ok = np.isfinite(a) and np.isfinite(b) and abs(b) > 1e-9 and key not in ("segments", "seconds", "steps")
                cells.append(f"{a / b:.2f}" if ok else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, help="an existing corpus folder (default: build a small one)")
    ap.add_argument("--rooms", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, help="build the corpus into this folder and keep it")
    ap.add_argument("--motions", type=Path, help="a folder of populate outputs (motion.npz files)")
    ap.add_argument("--min-seconds", type=float, default=1.5)
    args = ap.parse_args()

    import torch

    from scenemotion.body import load_body

    torch.set_num_threads(2)
    body = load_body("anny", "lowres")
    names = list(body.joint_names)
    leg = leg_length_m(names, body.rest_joints.detach().cpu().numpy())
    columns: dict[str, dict[str, float]] = {}
    mocap = mocap_stats(body, names, leg, args.min_seconds)
    columns["CMU mocap"] = summary(mocap, None)
    ref_speed = columns["CMU mocap"]["speed_mps"]
    columns["CMU mocap"]["cadence_at_mocap_speed"] = columns["CMU mocap"]["cadence_spm"]

    t0 = time.perf_counter()
    if args.corpus is not None:
        proc = corpus_stats(args.corpus, names, leg, args.min_seconds)
        where = str(args.corpus)
    else:
        from scenemotion.config import CorpusConfig
        from scenemotion.datasets.corpus.build import build_corpus

        config = CorpusConfig(rooms=args.rooms, minutes_per_room=args.minutes, episode_s=30.0, seed=args.seed,
                              mocap=False)
        with tempfile.TemporaryDirectory() as tmp:
            out = args.keep or Path(tmp) / "corpus"
            build_corpus(config, out, cache_root=Path(tmp) / "cache")
            proc = corpus_stats(out, names, leg, args.min_seconds)
        where = f"built: {args.rooms} rooms x {args.minutes} min, seed {args.seed}"
    columns["procedural"] = summary(proc, ref_speed)
    if args.motions is not None:
        columns["synthesized"] = summary(motions_stats(args.motions, leg, args.min_seconds), ref_speed)
    print(f"leg length (hip to ankle, rest) {leg:.3f} m; runs of 'walk' >= {args.min_seconds} s; "
          f"procedural corpus {where} ({time.perf_counter() - t0:.0f} s)")
    print()
    print(table(columns))


if __name__ == "__main__":
    main()
