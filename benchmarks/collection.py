"""Throughput of `populate_collection` on Dask: 1 vs 2 workers on the same rooms, the cached rerun, the
orchestration overhead per room, and peak memory per worker.

    python benchmarks/collection.py [--rooms 6] [--actions sit,stand] [--samples 1] [--workers 1,2]
                                    [--iterations N] [--keep DIR]

Rooms: the shipped sample rooms plus procedural ones (`make_room`) up to `--rooms`. Each worker count
runs cold (fresh scene cache and stage store: preprocessing included) against one local Prefect
server started here; the last count then runs again on its warm caches (every stage a cache hit).
Times are the flow's work after the Dask cluster is up (`seconds` in collection.json; cluster start-up
is printed apart). Overhead = flow time − Σ stage compute time / workers, per room, and as a share
of the room time (Σ compute / rooms). Targets (issue 7): 2 workers ≥ 1.8× the throughput of 1;
cached rerun ≤ 5 % of the first run; overhead ≤ 10 % of the room time; peak memory per worker ≤ 3 GB.
The machine is shared and has 2 cores: run nothing else beside it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault("SCENEMOTION_STATE", tempfile.mkdtemp(prefix="bench-collection-state-"))
os.environ.setdefault("PREFECT_HOME", os.path.join(os.environ["SCENEMOTION_STATE"], "prefect"))
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

from scenemotion.datasets.rooms import make_room  # noqa: E402

KINDS = ("office", "dining", "bedroom", "living")


def make_rooms(n: int, folder: Path) -> list[Path]:
    shipped = sorted((ROOT / "data" / "scenes").glob("*.ply"))[:n]
    rooms = []
    for p in shipped:
        for suffix in (".ply", ".labels.json"):
            shutil.copy(p.parent / (p.stem + suffix), folder / (p.stem + suffix))
        rooms.append(folder / p.name)
    for i in range(n - len(rooms)):
        rooms.append(make_room(KINDS[i % len(KINDS)], 10 + i, folder).mesh)
    return rooms


def stage_compute_s(summary: dict) -> float:
    return sum(st["compute_s"] for room in summary["rooms"].values() for seq in room["sequences"].values()
               for st in seq["stages"].values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rooms", type=int, default=6)
    ap.add_argument("--actions", default="sit,stand")
    ap.add_argument("--samples", type=int, default=1)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--iterations", type=int, default=None,
                    help="motion optimisation iterations (default: the config's, MotionOptimConfig.iterations)")
    ap.add_argument("--keep", default=None, help="keep outputs here (default: a temporary folder)")
    ap.add_argument("--pin", action="store_true", help="pin each worker to one core (SCENEMOTION_PIN_WORKERS=1): "
                    "the 1-worker run then uses one core, as the scaling target assumes")
    args = ap.parse_args()

    if args.pin:
        os.environ["SCENEMOTION_PIN_WORKERS"] = "1"
    from flows.collection import run_collection
    from flows.runtime import api_server, prefect_api

    work = Path(args.keep or tempfile.mkdtemp(prefix="bench-collection-"))
    (work / "rooms").mkdir(parents=True, exist_ok=True)
    rooms = make_rooms(args.rooms, work / "rooms")
    overrides = {"preview": False, "glb": False}
    if args.iterations is not None:
        overrides["optim"] = {"iterations": args.iterations}
    counts = [int(w) for w in args.workers.split(",")]
    server = api_server()
    rows = []
    try:
        with prefect_api(server):
            for w in counts:
                _, s = run_collection(rooms, [args.actions], args.samples, 0, str(work / f"out_w{w}"),
                                      str(work / f"cache_w{w}"), workers=w, config=overrides)
                rows.append((f"{w} worker{'s' if w > 1 else ''}, cold", w, s))
            w = counts[-1]
            _, s = run_collection(rooms, [args.actions], args.samples, 0, str(work / f"out_w{w}"),
                                  str(work / f"cache_w{w}"), workers=w, config=overrides)
            rows.append((f"{w} worker{'s' if w > 1 else ''}, cached rerun", w, s))
    finally:
        server.stop()

    iterations = args.iterations if args.iterations is not None else "default"
    print(f"\n{len(rooms)} rooms × '{args.actions}' × {args.samples} sample(s), optimisation {iterations} it., "
          f"workers {'pinned to one core each' if args.pin else 'unpinned'}")
    print(f"{'run':<26}{'start-up s':>11}{'flow s':>9}{'rooms/min':>11}{'Σ stage s':>11}"
          f"{'overhead/room s':>17}{'overhead %':>12}{'peak RSS/worker MB':>20}{'failed':>8}")
    base = {}
    for name, w, s in rows:
        compute = stage_compute_s(s)
        n = s["scenes"]
        overhead = (s["seconds"] - compute / w) / n
        share = 100 * overhead / (compute / n) if compute > 0 else float("nan")
        rss = max(r.get("worker_peak_rss_mb", 0) for r in s["rooms"].values())
        print(f"{name:<26}{s['startup_s']:>11.1f}{s['seconds']:>9.1f}{60 * n / s['seconds']:>11.2f}{compute:>11.1f}"
              f"{overhead:>17.2f}{share:>12.1f}{rss:>20.0f}{s['failed']:>8}")
        base[name] = s
    cold = [s for name, _, s in rows if name.endswith("cold")]
    if len(cold) >= 2:
        print(f"\nthroughput {counts[-1]} vs {counts[0]} workers: {cold[0]['seconds'] / cold[-1]['seconds']:.2f}× "
              "(target ≥ 1.8×)")
    print(f"cached rerun / first run ({counts[-1]} workers): {100 * rows[-1][2]['seconds'] / cold[-1]['seconds']:.1f} % "
          "(target ≤ 5 %)")
    print(f"outputs and caches: {work}")


if __name__ == "__main__":
    main()
