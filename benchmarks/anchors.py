"""Stage-1 anchors on the corpus's test rooms (unseen in training): the paper's Table 1, plausibility,
semantic correctness and time per anchor.

    python benchmarks/anchors.py --corpus CORPUS_DIR [--cache DIR] [--checkpoints data/checkpoints]
        [--per-action 100] [--seed 0] [--quick]

The measurement is the library's (`scenemotion.evaluation.anchors_table`, the Table 1 part of
`scenemotion evaluate`): Baseline (POSA-like placement, top-k sampling), + S (same-action penalty),
+ S + R (Place Refiner), each without / with L-BFGS optimisation; per (room, action) one sequence of
`--per-action` anchors of that action, the same poses and selection seed for every variant; K-means
(K = 20, seeded numpy k-means++) on (θ, t, φ) and (t, φ), averaged over (room, action). This script adds
the time per anchor of `sample_anchors` at the default settings.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.anchors import sample_anchors  # noqa: E402
from scenemotion.config import DEFAULT_ANCHORS  # noqa: E402
from scenemotion.evaluation import EvalSettings, aggregate, corpus_rooms, evaluate_room, load_eval_models  # noqa: E402
from scenemotion.evaluation.report import table1_markdown  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--cache", default=None, help="scene cache (default CORPUS/cache)")
    ap.add_argument("--checkpoints", default=DEFAULT_ANCHORS.checkpoint_dir)
    ap.add_argument("--per-action", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="smoke run: the --quick setting of scenemotion evaluate")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cache = args.cache or str(Path(args.corpus) / "cache")
    base = EvalSettings.quick() if args.quick else EvalSettings(anchors_per_action=args.per_action)
    settings = base.replace(tables=("anchors",), seed=args.seed).with_checkpoints(args.checkpoints)
    models = load_eval_models(settings)
    rooms = corpus_rooms(args.corpus)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        results = aggregate([evaluate_room(r, settings, models, stats_dir=tmp, cache_root=cache) for r in rooms])
    print(f"Test rooms: {', '.join(r.room_id for r in rooms)}; {time.perf_counter() - t0:.0f} s\n")
    print("\n".join(table1_markdown(results["table1"], results["settings"])))

    # time per anchor at the default settings, through the public API
    actions = list(settings.anchor_actions)
    scene = preprocess_scene(rooms[0].mesh, settings.pipeline.preprocess, cache_root=cache)
    t0 = time.perf_counter()
    out = sample_anchors(scene, actions, 5, args.seed, settings.pipeline.anchors, models=models.anchors,
                         body=models.body, scene_name=rooms[0].room_id)
    total = time.perf_counter() - t0
    n = out.pose.shape[0] * out.pose.shape[1]
    tm = out.meta["timings_s"]
    print(f"\nTime per anchor (sample_anchors, defaults, {n} anchors in {rooms[0].room_id}, 1 CPU thread): "
          f"{total / n:.3f} s — pose {tm['pose_s'] / n:.4f}, place {tm['place_s'] / n:.3f}, "
          f"refine {tm['refine_s'] / n:.4f}, optimise {tm['optimize_s'] / n:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
