"""Stage-3 motion completion on the corpus's test rooms (unseen in training): the paper's Table 3 (FD, APD,
without / with the motion optimisation) and the supplement's physical-plausibility table.

    python benchmarks/completion.py --corpus CORPUS_DIR [--cache DIR] [--pairs 100] [--motions 10]
        [--opt-pairs 10] [--apd-frames 60] [--seed 0] [--threads 1] [--quick]

The measurement is the library's (`scenemotion.evaluation.motion_table`, the Table 3 part of
`scenemotion evaluate`; see its docstring for the anchor pairs, seeds, APD and FD features). Counts are
per room there, so `--pairs` and `--opt-pairs` (totals over the test rooms) are split evenly over the
rooms, rounding up. `--threads` is kept for compatibility: each room runs on one torch thread
(`scenemotion.threads.single_thread`). Same arguments → same numbers.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.evaluation import (  # noqa: E402
    EvalSettings,
    aggregate,
    corpus_rooms,
    evaluate_reference,
    evaluate_room,
    load_eval_models,
)
from scenemotion.evaluation.report import table3_markdown, timings_markdown  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=Path("corpus"))
    ap.add_argument("--cache", default=".cache")
    ap.add_argument("--pairs", type=int, default=100, help="anchor pairs over all test rooms (paper: 100)")
    ap.add_argument("--motions", type=int, default=10, help="motions per pair (paper: 10)")
    ap.add_argument("--opt-pairs", type=int, default=10, help="the first N pairs (over all rooms) are also optimised")
    ap.add_argument("--apd-frames", type=int, default=60, help="frames each motion is resampled to for APD")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="kept for compatibility; each room runs on one thread")
    ap.add_argument("--quick", action="store_true", help="smoke run: the --quick setting of scenemotion evaluate")
    args = ap.parse_args()
    if args.motions < 2 or args.pairs < 1:
        ap.error("--motions must be >= 2 (APD compares motions of one pair) and --pairs >= 1")
    rooms = corpus_rooms(args.corpus)
    per_room = lambda n: math.ceil(n / len(rooms))  # noqa: E731
    if args.quick:
        base = EvalSettings.quick()
    else:
        base = EvalSettings(motion_pairs=per_room(args.pairs), motions_per_pair=args.motions,
                            opt_pairs=min(per_room(args.opt_pairs), per_room(args.pairs)), apd_frames=args.apd_frames)
    settings = base.replace(tables=("motion",), seed=args.seed)
    t0 = time.perf_counter()
    models = load_eval_models(settings)
    with tempfile.TemporaryDirectory() as tmp:
        parts = []
        for r in rooms:
            parts.append(evaluate_room(r, settings, models, stats_dir=tmp, cache_root=args.cache))
            print(f"room {r.room_id} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        parts.append(evaluate_reference(args.corpus, settings, stats_dir=tmp, cache_root=args.cache))
        results = aggregate(parts)
    print(f"## Motion completion on the corpus test rooms ({', '.join(r.room_id for r in rooms)})\n")
    print(f"Settings digest {results['settings_digest']} (pipeline config {settings.pipeline.digest()}); "
          "checkpoints: " + ", ".join(f"{k} {v[:12]}" for k, v in sorted(results["checkpoints"].items())) +
          (" (--quick)" if args.quick else "") + "\n")
    print("\n".join(table3_markdown(results["table3"], results["settings"])))
    print("\n### Time per stage\n")
    print("\n".join(timings_markdown(results["timings"])))
    print(f"\nTotal wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
