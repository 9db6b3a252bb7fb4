"""Plausibility of people in rooms never seen in training: the measures of issue 15 over make-room seeds the
training corpus never used (it takes seeds 0–9), optionally with each room's scan-like shell too.

Per room × seed one `populate` of `sit,lie,stand` (lie left out in rooms with neither bed nor sofa), every
sample measured against the room's own field and furniture layout:
- failed sequences and failed samples (reachability and the rest), with their errors;
- sit / lie anchors on the right furniture (sit: chair, sofa or bed; lie: bed or sofa; from the layout);
- non-collision (share of vertices in the free space), frames with a vertex ≥ 5 cm inside the scene,
  frames with a vertex outside the room;
- floating frames (no vertex within 3 cm of a surface), contact within 2 cm per frame;
- the largest vertex move between two frames;
- the gait of the walking frames (`metrics.gait`): stance ratio, step length / leg length, mid-stance
  ankle speed.

    .venv/bin/python benchmarks/plausibility.py [--rooms 5] [--seeds 2] [--first-seed 100] [--scans]
        [--checkpoints DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenemotion.config import DEFAULT_POPULATE, DEFAULT_SCAN  # noqa: E402
from scenemotion.datasets.rooms import make_room  # noqa: E402
from scenemotion.errors import ScenemotionError  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.io.layout import load_furniture  # noqa: E402
from scenemotion.metrics.gait import leg_length_m, motion_gait_stats, steady_walking, summarize_gait  # noqa: E402
from scenemotion.metrics.physical import outside_room  # noqa: E402
from scenemotion.pipeline import load_pipeline_models, populate  # noqa: E402

KINDS = ("bedroom", "living", "apartment", "office", "dining")
RIGHT = {"sit": {"chair", "sofa", "bed"}, "lie": {"bed", "sofa"}}
FLOATING_M = 0.03
CONTACT_M = 0.02
DEEP_M = 0.05


def furniture_under(layout, xy: np.ndarray) -> str | None:
    """The label of the layout item whose footprint holds `xy`, else None."""
    import shapely

    for item in layout.items:
        if shapely.Polygon(item.footprint).buffer(0.05).contains(shapely.Point(*xy)):
            return item.label
    return None


def measure_sample(sample, pre, layout, body) -> dict[str, float]:
    v = sample.vertices
    sdf = pre.sdf.query(v.reshape(-1, 3)).reshape(v.shape[:2])
    regions = pre.sdf.region_at(v)
    out = {"frames": len(v), "non_collision": float((sdf >= 0).mean()),
           "deep": float((sdf <= -DEEP_M).any(1).mean()), "outside": outside_room(regions, sdf),
           "floating": float((np.abs(sdf).min(1) > FLOATING_M).mean()),
           "contact_2cm": float((sdf < CONTACT_M).any(1).mean()),
           "max_vertex_move_m": float(np.linalg.norm(np.diff(v, axis=0), axis=-1).max()) if len(v) > 1 else 0.0}
    right = {"sit": [0, 0], "lie": [0, 0]}
    for i, a in enumerate(sample.anchors.actions):
        if a in right:
            right[a][1] += 1
            right[a][0] += furniture_under(layout, sample.anchors.contact_xy[0, i]) in RIGHT[a]
    out.update({f"{a}_right": r[0] for a, r in right.items()}, **{f"{a}_anchors": r[1] for a, r in right.items()})
    floor_z = float(pre.floor.floor_z)
    labels = steady_walking(sample.joints, sample.completed.frame_actions, body.joint_names, 30.0, floor_z,
                            float(body.rest_joints[0, 2]))
    stats = motion_gait_stats(sample.joints, labels, body.joint_names, 30.0, floor_z,
                              leg_length_m(body.joint_names, body.rest_joints.numpy()))
    out.update({f"gait_{k}": v for k, v in summarize_gait(stats).items()})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=5, help="rooms, cycling through the kinds")
    ap.add_argument("--seeds", type=int, default=2, help="populate seeds per room")
    ap.add_argument("--first-seed", type=int, default=100, help="make-room seed of the first room")
    ap.add_argument("--samples", type=int, default=1)
    ap.add_argument("--scans", action="store_true", help="also each room's scan-like shell")
    ap.add_argument("--json", default=None, help="write every measurement to this file")
    ap.add_argument("--checkpoints", default=None, help="folder of all checkpoints (default data/checkpoints)")
    args = ap.parse_args()
    config = DEFAULT_POPULATE.replace(glb=False, preview=False)
    if args.checkpoints:
        config = config.with_checkpoints(args.checkpoints)
    models = load_pipeline_models(config)
    rows, failures = [], []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for r in range(args.rooms):
            kind, seed = KINDS[r % len(KINDS)], args.first_seed + r
            files = make_room(kind, seed, root / "rooms")
            meshes = [("thick", files.mesh)]
            if args.scans:
                from scenemotion.datasets.scan import scan_room

                meshes.append(("scan", scan_room(files.mesh, root / "rooms", seed, DEFAULT_SCAN).mesh))
            layout = load_furniture(files.furniture)
            labels = {i.label for i in layout.items}
            actions = [a for a in ("sit", "lie", "stand") if a != "lie" or labels & {"bed", "sofa"}]
            truth = preprocess_scene(files.mesh, config.preprocess, cache_root=root / "cache")
            for mesh_kind, mesh in meshes:
                for s in range(args.seeds):
                    name = f"{kind}_{seed} {mesh_kind} seed {s}"
                    try:
                        res = populate(mesh, actions, args.samples, s, config, cache_root=str(root / "cache"),
                                       models=models)
                    except ScenemotionError as exc:
                        failures.append((name, "sequence", f"{type(exc).__name__}: {exc}"))
                        continue
                    for k, f in res.failures.items():
                        failures.append((name, f"sample {k}", f.error))
                    for sample in res.samples:
                        rows.append({"room": f"{kind}_{seed}", "mesh": mesh_kind, "seed": s,
                                     **measure_sample(sample, truth, layout, models.body)})
                    print(f"{name}: {len(res.samples)} samples", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "failures": failures}, indent=1))
    n_seq = args.rooms * args.seeds * (2 if args.scans else 1)
    frames = np.array([r["frames"] for r in rows], float)

    def pooled(key: str) -> float:  # frame-weighted mean over samples
        vals = np.array([r[key] for r in rows], float)
        return float((vals * frames).sum() / frames.sum()) if len(rows) else float("nan")

    def median(key: str) -> float:
        vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
        return float(np.median(vals)) if vals else float("nan")

    sit = sum(r["sit_right"] for r in rows), sum(r["sit_anchors"] for r in rows)
    lie = sum(r["lie_right"] for r in rows), sum(r["lie_anchors"] for r in rows)
    print(f"{args.rooms} rooms (make-room seeds {args.first_seed}–{args.first_seed + args.rooms - 1}) × "
          f"{args.seeds} seeds × {args.samples} samples{', thick and scan' if args.scans else ''}; "
          f"{len(rows)} samples, {int(frames.sum())} frames; {time.perf_counter() - t0:.0f} s")
    print()
    print("| measure | value |")
    print("|---|---|")
    seq_failed = sum(1 for f in failures if f[1] == "sequence")
    print(f"| sequences failing | {seq_failed} of {n_seq} |")
    print(f"| samples failing (of sequences that ran) | {sum(1 for f in failures if f[1] != 'sequence')} |")
    print(f"| sit on a seat / bed / sofa | {sit[0]} of {sit[1]} ({100 * sit[0] / max(sit[1], 1):.0f} %) |")
    print(f"| lie on a bed / sofa | {lie[0]} of {lie[1]} ({100 * lie[0] / max(lie[1], 1):.0f} %) |")
    print(f"| non-collision (vertices) | {100 * pooled('non_collision'):.2f} % |")
    print(f"| frames with a vertex ≥ 5 cm inside | {100 * pooled('deep'):.2f} % |")
    print(f"| frames with a vertex outside the room | {100 * pooled('outside'):.2f} % |")
    print(f"| floating frames (no vertex within 3 cm) | {100 * pooled('floating'):.2f} % |")
    print(f"| contact within 2 cm (per frame) | {100 * pooled('contact_2cm'):.2f} % |")
    print(f"| largest vertex move per frame | {max((r['max_vertex_move_m'] for r in rows), default=float('nan')):.3f} m "
          f"(median {median('max_vertex_move_m'):.3f}) |")
    for key, label in (("gait_stance_ratio", "stance ratio (median)"), ("gait_step_length_legs", "step length / leg (median)"),
                       ("gait_mid_stance_speed_mps", "mid-stance ankle speed m/s (median)"),
                       ("gait_swing_height_m", "swing height m (median)"), ("gait_alternation", "alternation (median)"),
                       ("gait_stride_time_cv", "stride-time CV (median)"), ("gait_pelvis_bob_m", "pelvis bob m (median)"),
                       ("gait_cadence_spm", "cadence steps/min (median)")):
        print(f"| {label} | {median(key):.3f} |")
    for name, where, error in failures:
        print(f"- {name} {where}: {error[:200]}")


if __name__ == "__main__":
    main()
