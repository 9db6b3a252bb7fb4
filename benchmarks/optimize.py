"""Motion optimisation speed and effect: `optimize_motion` on a perturbed walk in a box room, per sequence
length and penetration vertex subset, next to the full-vertex objective as the peer.

    .venv/bin/python benchmarks/optimize.py [--frames 100,300] [--strides 4,8,1] [--iterations 100]
        [--runs 10] [--threads 1]

The motion is the corpus' procedural walk (`scenemotion.datasets.corpus.gait.walk`, fixed style) along
a U-shaped path past a 0.75 m cabinet, cut to T frames, then spoiled the way a completion network
spoils it: the body sinks 5 cm into the floor (ramped in over 10 frames from the anchors at both
ends), the pelvis sways ±2 cm along x at 1.5 Hz (stance feet slide) and 9 frames are pushed 23 cm
sideways into the cabinet. Table 1 times the whole `optimize_motion` call (Anny low-res, CPU, one
thread by default) with the penetration (`penetration_stats`, all vertices), stance-foot skating
(`foot_skate_m` on the stance feet detected before optimising) and anchor error before and after;
stride 1 is every vertex (the peer without the subset). Wall and CPU seconds are both given: the
machine may be shared, and with one thread CPU time is the work done. Table 2 is the body forward
and forward + backward alone at T frames, all vertices vs the default subset (median wall ms of
`--runs`). Peak RSS is the process' high-water mark after each row.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from measure import median_ms, peak_rss_mb  # noqa: E402

from scenemotion.body import load_body, pose_code  # noqa: E402
from scenemotion.config import MotionOptimConfig  # noqa: E402
from scenemotion.datasets.corpus.gait import GaitStyle, RigGeometry, walk  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.geometry.sdf_torch import TorchSDF  # noqa: E402
from scenemotion.optimize import foot_skate_m, optimization_vertex_ids, optimize_motion, penetration_stats  # noqa: E402

from conftest import box, shell, write  # noqa: E402

FPS = 30.0


def spoiled_walk(body, floor_z: float, frames: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(pose (T, D), orient (T, 6), transl (T, 3)): the walk past the cabinet, sunk, swaying and pushed."""
    rig = RigGeometry.from_joints(body.joint_names, body.rest_joints.double().numpy())
    path = np.array([[0.6, 0.75], [5.4, 0.75], [5.4, 3.3], [0.6, 3.3]])
    w = walk(path, floor_z, -np.pi / 2, body.bone_names, rig, np.random.default_rng(0), FPS, GaitStyle())
    if len(w.transl) < frames:
        raise SystemExit(f"the walk has {len(w.transl)} frames, fewer than --frames {frames}")
    n = np.arange(frames)
    transl = w.transl[:frames].copy()
    ramp = np.clip(np.minimum(n, frames - 1 - n) / 10.0, 0, 1)
    transl[:, 2] -= 0.05 * ramp
    transl[:, 0] += 0.02 * np.sin(2 * np.pi * 1.5 * n / FPS) * ramp
    push = np.flatnonzero(np.abs(w.transl[:frames, 0] - 3.0) < 0.15)[:9]
    transl[push, 1] += 0.23 * np.sin(np.pi * (np.arange(len(push)) + 1) / (len(push) + 1))
    return (pose_code.encode(torch.as_tensor(w.local[:frames], dtype=torch.float32)),
            pose_code.rotmat_to_6d(torch.as_tensor(w.root[:frames], dtype=torch.float32)),
            torch.as_tensor(transl, dtype=torch.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", default="100,300")
    ap.add_argument("--strides", default="4,8,1")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", default=None, help="scene cache folder (default: a temporary one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames = [int(s) for s in args.frames.split(",")]
    strides = [int(s) for s in args.strides.split(",")]

    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="optimize_bench_"))
    mesh = write(shell(6.0, 4.0) + [box([1.2, 0.7, 0.75], [3.0, 1.45, 0.375])], tmp / "room.ply")
    scene = preprocess_scene(mesh, cache_root=args.cache or tmp / "cache")
    sdf = TorchSDF(scene.sdf)
    body = load_body("anny", "lowres")
    print(f"torch {torch.__version__}, {args.threads} thread(s), Anny low-res ({body.num_vertices} vertices), "
          f"{args.iterations} Adam iterations, lr {MotionOptimConfig().lr}")

    # the first optimiser step of a process pays torch.optim's lazy imports (~1.5 s): keep it out of the rows
    warm = spoiled_walk(body, scene.floor.floor_z, min(frames))
    optimize_motion(body, sdf, scene.floor, *warm, [0], MotionOptimConfig(iterations=2), FPS)

    print("\n| T | vertices (stride) | seconds (wall) | CPU seconds | CPU s / iteration "
          "| penetration mean / max before (mm) | after (mm) | stance skating before → after (m/s) "
          "| anchor joint error (mm) | peak RSS (MB) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for t in frames:
        pose, orient, transl = spoiled_walk(body, scene.floor.floor_z, t)
        anchors = np.array([0, t - 1])
        pen0 = penetration_stats(body, sdf, pose, orient, transl)
        for stride in strides:
            config = MotionOptimConfig(iterations=args.iterations, penetration_vertex_stride=stride)
            cpu0 = time.process_time()
            res = optimize_motion(body, sdf, scene.floor, pose, orient, transl, anchors, config, FPS)
            cpu = time.process_time() - cpu0
            pen1 = penetration_stats(body, sdf, res.pose, res.global_orient, res.transl)
            skate0 = foot_skate_m(body, scene.floor, pose, orient, transl, FPS, stance=res.stance)
            skate1 = foot_skate_m(body, scene.floor, res.pose, res.global_orient, res.transl, FPS, stance=res.stance)
            with torch.no_grad():
                j0 = body(pose[anchors], orient[anchors], transl[anchors]).joints
                j1 = body(res.pose[anchors], res.global_orient[anchors], res.transl[anchors]).joints
            err = float((j1 - j0).norm(dim=-1).max()) * 1e3
            k = len(optimization_vertex_ids(body, stride))
            print(f"| {t} | {k} ({stride}) | {res.seconds:.2f} | {cpu:.2f} | {cpu / max(args.iterations, 1):.4f} "
                  f"| {pen0.mean_m * 1e3:.1f} / {pen0.max_m * 1e3:.1f} "
                  f"| {pen1.mean_m * 1e3:.1f} / {pen1.max_m * 1e3:.1f} "
                  f"| {skate0:.3f} → {skate1:.3f} | {err:.2f} | {peak_rss_mb():.0f} |")

    ids = optimization_vertex_ids(body, MotionOptimConfig().penetration_vertex_stride)
    print(f"\nBody alone, ms (median of {args.runs}); subset = every "
          f"{MotionOptimConfig().penetration_vertex_stride}th vertex + soles ({len(ids)} vertices)\n")
    print("| T | forward, all vertices | forward, subset | fwd+bwd, all vertices | fwd+bwd, subset |")
    print("|---|---|---|---|---|")
    for t in frames:
        pose, orient, transl = spoiled_walk(body, scene.floor.floor_z, t)
        leaves = [x.clone().requires_grad_(True) for x in (pose, orient, transl)]
        row = []
        for backward in (False, True):
            for vid in (None, ids):
                if backward:
                    def fn(vid=vid) -> None:
                        out = body(*leaves, vertex_ids=vid)
                        (out.vertices.square().sum() + out.joints.square().sum()).backward()
                else:
                    def fn(vid=vid) -> None:
                        with torch.no_grad():
                            body(pose, orient, transl, vertex_ids=vid)
                row.append(median_ms(fn, args.runs, warmup=2))
        print(f"| {t} | " + " | ".join(f"{x:.1f}" for x in row) + " |")
    print(f"\npeak RSS {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
