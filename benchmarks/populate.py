"""Time of one `populate` (a sample room, 3 actions, 1 sample) per stage, and peak memory.

    python benchmarks/populate.py [--scene data/scenes/apartment_0.ply] [--actions sit,lie,stand]
                                  [--repeat 3] [--threads 1] [--out /tmp/populate_bench]

Models are loaded once (timed apart); the scene's preprocessing is a cache hit after the first
(untimed) warm-up run, as it is for any room populated again. Prints the median over `--repeat` runs
with different seeds, the min–max spread (the machine is shared: read ratios, not absolute numbers)
and the peak resident memory of the process.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from measure import peak_rss_mb  # noqa: E402

from scenemotion.config import DEFAULT_POPULATE  # noqa: E402
from scenemotion.pipeline import load_pipeline_models, populate  # noqa: E402

STAGES = ("anchors", "planning", "completion", "optimisation", "body", "metrics")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "data" / "scenes" / "apartment_0.ply"))
    ap.add_argument("--actions", default="sit,lie,stand")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", default=str(ROOT / ".cache"))
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    actions = [a for a in args.actions.split(",") if a]

    t0 = time.perf_counter()
    models = load_pipeline_models(DEFAULT_POPULATE)
    load_s = time.perf_counter() - t0
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="populate_bench_"))
    populate(args.scene, actions, 1, 1000, DEFAULT_POPULATE, out=out / "warmup", cache_root=args.cache, models=models)

    rows: dict[str, list[float]] = {s: [] for s in (*STAGES, "export", "total")}
    frames = []
    for r in range(args.repeat):
        t = time.perf_counter()
        res = populate(args.scene, actions, 1, r, DEFAULT_POPULATE, out=out / f"run{r}", cache_root=args.cache,
                       models=models)
        total = time.perf_counter() - t
        sample = res.samples[0]
        for s in STAGES:
            rows[s].append(sample.timings_s.get(s, 0.0))
        rows["export"].append(res.report["timings_s"].get("export", 0.0))
        rows["total"].append(total)
        frames.append(sample.metrics["frames"])

    peak_gb = peak_rss_mb() / 1024
    print(f"populate {Path(args.scene).name} --actions {args.actions} --samples 1, {args.repeat} seeds, "
          f"{args.threads} torch thread(s); models loaded once in {load_s:.2f} s; "
          f"frames per run {min(frames)}–{max(frames)}")
    print()
    print("| stage | median s | min–max s | share of total |")
    print("|---|---|---|---|")
    med_total = statistics.median(rows["total"])
    for name, vals in rows.items():
        med = statistics.median(vals)
        share = "" if name == "total" else f"{100 * med / med_total:.0f} %"
        print(f"| {name} | {med:.2f} | {min(vals):.2f}–{max(vals):.2f} | {share} |")
    print()
    print(f"peak RSS {peak_gb:.2f} GB (whole process: models, scene, {args.repeat + 1} runs)")


if __name__ == "__main__":
    main()
