"""Scale of `populate_collection` on a Prefect server backed by a real PostgreSQL 15: one collection of N
generated rooms on a Dask LocalCluster, the server's memory as rooms finish, then the cached rerun.

    python benchmarks/collection_scale.py [--rooms 1000] [--workers 2] [--keep DIR]
                                          [--actions stand] [--iterations 5] [--voxel 0.075]

Rooms: `make_room` of the four kinds, seeds 1000.. (reused from `<keep>/rooms` when already there). Each
invocation starts PostgreSQL (tests/postgres.py, fsync on) and a fresh state folder, so `run_collection`
starts its own Prefect server on that database and the first run is cold (fresh out, cache and Prefect
home); the rerun uses the same folders (every stage a cache hit). A sampler thread records, every
`SAMPLE_S`, the RSS of the `prefect server start` process tree (a descendant of this process) and how many
rooms have finished (their `<out>/<room>/<sequence>/report.json` exists).

Cheap rooms, ~3 s of compute each here (2 workers on 2 cores): one sequence, 1 sample, 5 optimisation
steps, no preview, glTF or BVH, and a 7.5 cm SDF grid (the default 5 cm one makes preprocessing ~5 s of
the ~6 s a room then costs); the point is the orchestration around the rooms, not their work.

Times are the flow's work after the Dask cluster is up (`seconds` in collection.json). Overhead = flow
time − Σ stage compute time / workers, per room. Targets (the scale issue): every room finishes; overhead
≤ 0.3 s per room; server RSS growth ≤ 200 MB from 100 to 1,000 rooms finished (for N < 1000: from 10 %
to 100 % of N); cached rerun ≤ 5 % of the first run. The machine is shared and has 2 cores: run nothing
else beside it. Without --keep, the temporary folder is removed at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

KINDS = ("office", "dining", "bedroom", "living")
FIRST_SEED = 1000
#: seconds between two samples of the server's memory and the rooms finished
SAMPLE_S = 0.5
#: per-room overhead, server memory growth and cached-rerun share the issue asks for
TARGET_OVERHEAD_S = 0.3
TARGET_GROWTH_MB = 200.0
TARGET_RERUN_SHARE = 0.05


@dataclass
class Sample:
    """One look at the run: seconds since it started, rooms finished, the server tree's RSS (None: no server)."""

    t: float
    finished: int
    rss_mb: float | None


def make_rooms(n: int, folder: Path) -> tuple[list[Path], int]:
    """(N generated rooms in `folder`, how many were made now): kinds cycling, seeds from FIRST_SEED; rooms
    already written there (all three files) are reused."""
    from scenemotion.datasets.rooms import make_room

    folder.mkdir(parents=True, exist_ok=True)
    rooms, made = [], 0
    for i in range(n):
        kind, seed = KINDS[i % len(KINDS)], FIRST_SEED + i
        mesh = folder / f"{kind}_{seed}.ply"
        if not all((folder / f"{kind}_{seed}{s}").is_file() for s in (".ply", ".labels.json", ".furniture.json")):
            mesh, made = Path(make_room(kind, seed, folder).mesh), made + 1
        rooms.append(mesh)
    return rooms, made


def server_rss_mb() -> float | None:
    """RSS (MB) of the `prefect server start` process among this process's descendants, with its own
    children; None while no server runs."""
    import psutil

    for proc in psutil.Process().children(recursive=True):
        try:
            cmd = proc.cmdline()
            if "prefect" in cmd and "server" in cmd and "start" in cmd:
                tree = [proc, *proc.children(recursive=True)]
                return sum(p.memory_info().rss for p in tree) / 2**20
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return None


class Sampler(threading.Thread):
    """Records a `Sample` every SAMPLE_S until stopped: the server's RSS and the rooms finished in `out`."""

    def __init__(self, out: Path, rooms: list[Path], sequence_id: str) -> None:
        super().__init__(name="scale-sampler", daemon=True)
        self.out, self.sequence_id = out, sequence_id
        self.pending = {r.stem for r in rooms}
        self.total = len(self.pending)
        self.samples: list[Sample] = []
        self.halt = threading.Event()
        self.t0 = time.perf_counter()

    def finished(self) -> int:
        """Rooms whose report exists (written as a room's last stage ends, or when it fails)."""
        for stem in [s for s in self.pending if (self.out / s / self.sequence_id / "report.json").is_file()]:
            self.pending.discard(stem)
        return self.total - len(self.pending)

    def run(self) -> None:
        while not self.halt.is_set():
            self.samples.append(Sample(time.perf_counter() - self.t0, self.finished(), server_rss_mb()))
            self.halt.wait(SAMPLE_S)

    def stop(self) -> list[Sample]:
        self.halt.set()
        self.join()
        return self.samples


def milestones(n: int) -> list[int]:
    """Rooms finished at which the server's RSS is reported: 100, 500, 1000 (N ≥ 1000), else 10/50/100 % of N."""
    return [100, 500, 1000] if n >= 1000 else sorted({max(1, math.ceil(n * f)) for f in (0.1, 0.5, 1.0)})


def rss_at(samples: list[Sample], finished: int) -> tuple[float | None, bool]:
    """(server RSS at the first sample with ≥ `finished` rooms done, whether it was exact): when the server
    had stopped by then, the last sample with a server (exact False)."""
    for s in samples:
        if s.finished >= finished and s.rss_mb is not None:
            return s.rss_mb, True
    alive = [s for s in samples if s.rss_mb is not None]
    return (alive[-1].rss_mb, False) if alive else (None, False)


def room_compute_s(summary: dict[str, Any]) -> list[float]:
    """Σ stage compute seconds of every room of a run summary."""
    return [sum(st["compute_s"] for seq in room["sequences"].values() for st in seq["stages"].values())
            for room in summary["rooms"].values()]


def stage_means(summary: dict[str, Any]) -> dict[str, float]:
    """Mean compute seconds per stage over the rooms of a run summary, in pipeline order."""
    from scenemotion.ids import STAGES

    per: dict[str, list[float]] = {stage: [] for stage in STAGES}
    for room in summary["rooms"].values():
        for seq in room["sequences"].values():
            for stage, st in seq["stages"].items():
                per.setdefault(stage, []).append(st["compute_s"])
    return {stage: statistics.mean(v) for stage, v in per.items() if v}


def verdict(ok: bool) -> str:
    """The mark beside a measure with a target."""
    return "ok" if ok else "MISSED"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rooms", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", default=None, help="work here and keep it; rooms already in <keep>/rooms are reused")
    ap.add_argument("--actions", default="stand", help="one action sequence, e.g. stand or sit,stand")
    ap.add_argument("--iterations", type=int, default=5, help="motion optimisation iterations")
    ap.add_argument("--voxel", type=float, default=0.075, help="SDF voxel edge in metres (preprocessing's cost)")
    args = ap.parse_args()

    work = Path(args.keep).resolve() if args.keep else Path(tempfile.mkdtemp(prefix="bench-scale-"))
    for old in ("state", "out", "cache"):  # this benchmark's own folders: every invocation starts cold
        shutil.rmtree(work / old, ignore_errors=True)
    # a fresh state folder: run_collection starts its own server (none kept by another run is recorded there)
    os.environ["SCENEMOTION_STATE"] = str(work / "state")
    os.environ["PREFECT_HOME"] = str(work / "state" / "prefect")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    os.environ.pop("PREFECT_API_URL", None)

    from postgres import postgres_available, postgres_server, query

    reason = postgres_available()
    if reason:
        sys.exit(f"collection_scale: {reason}")
    from flows.collection import run_collection

    t = time.perf_counter()
    rooms, made = make_rooms(args.rooms, work / "rooms")
    made_s = time.perf_counter() - t
    overrides = {"optim": {"iterations": args.iterations}, "preview": False, "glb": False, "bvh": False,
                 "preprocess": {"voxel_m": args.voxel}}
    sequence_id = f"{args.actions.replace(',', '-')}_seed0"
    out, cache = work / "out", work / "cache"

    def collect() -> tuple[Any, dict[str, Any], float]:
        t = time.perf_counter()
        state, summary = run_collection(rooms, [args.actions], samples=1, seed=0, out=str(out), cache=str(cache),
                                        workers=args.workers, config=overrides)
        return state, summary, time.perf_counter() - t

    with postgres_server(work / "postgres", durable=True) as url:
        os.environ["PREFECT_API_DATABASE_CONNECTION_URL"] = url
        sampler = Sampler(out, rooms, sequence_id)
        sampler.start()
        try:
            state1, first, wall1 = collect()
        finally:
            samples = sampler.stop()
        (work / "collection-first.json").write_text(json.dumps(first, indent=1))  # the rerun rewrites out/
        state2, rerun, wall2 = collect()
        (db_bytes, task_runs, flow_runs), = query(url, "SELECT pg_database_size('prefect'), "
                                                  "(SELECT count(*) FROM task_run), (SELECT count(*) FROM flow_run)")
    if "rooms" not in first or "rooms" not in rerun:
        sys.exit(f"collection_scale: a run wrote no summary: {first.get('error') or rerun.get('error')}")

    n, w = len(rooms), args.workers
    print(f"\n{n} rooms ({made} made in {made_s:.0f} s, {n - made} reused) × '{args.actions}' × 1 sample, "
          f"optimisation {args.iterations} it., voxel {args.voxel} m, no preview/glTF/BVH, {w} workers; "
          "Prefect on PostgreSQL 15")
    print(f"{'run':<14}{'state':>11}{'wall s':>9}{'start-up s':>12}{'flow s':>9}{'rooms/min':>11}{'Σ stage s':>11}"
          f"{'overhead/room s':>17}{'failed':>8}")
    for name, state, s, wall in (("first", state1, first, wall1), ("cached rerun", state2, rerun, wall2)):
        compute = sum(room_compute_s(s))
        overhead = (s["seconds"] - compute / w) / s["scenes"]
        print(f"{name:<14}{state.name:>11}{wall:>9.1f}{s['startup_s']:>12.1f}{s['seconds']:>9.1f}"
              f"{60 * s['scenes'] / s['seconds']:>11.2f}{compute:>11.1f}{overhead:>17.3f}{s['failed']:>8}")
    per_room = room_compute_s(first)
    room_s = [room["seconds"] for room in first["rooms"].values()]
    call_s = [sum(st["call_s"] for seq in room["sequences"].values() for st in seq["stages"].values())
              for room in first["rooms"].values()]
    print("\nwhere the first run's overhead goes, mean per room: "
          f"stage task calls − stage compute {statistics.mean(call_s) - statistics.mean(per_room):.3f} s "
          f"(Prefect's task engine in the worker), room task − stage calls "
          f"{statistics.mean(room_s) - statistics.mean(call_s):.3f} s (scene digest, artifact), "
          f"flow − Σ room tasks / workers {(first['seconds'] - sum(room_s) / w) / n:.3f} s (submission, "
          "scheduling, the last rooms' tail)")
    worker_mb = max((room.get("worker_peak_rss_mb", 0.0) for room in first["rooms"].values()), default=0.0)
    print(f"peak worker RSS (first run): {worker_mb:.0f} MB")
    print(f"\nroom compute (first run, Σ stages): mean {statistics.mean(per_room):.2f} s, median "
          f"{statistics.median(per_room):.2f} s, max {max(per_room):.2f} s; mean per stage: "
          + ", ".join(f"{stage} {seconds:.2f} s" for stage, seconds in stage_means(first).items()))

    print(f"\n{'rooms finished':>15}{'server RSS MB':>15}")
    marks = milestones(n)
    rss = {m: rss_at(samples, m) for m in marks}
    for m in marks:
        value, exact = rss[m]
        shown = "no sample" if value is None else f"{value:.0f}" + ("" if exact else "*")
        print(f"{m:>15}{shown:>15}")
    if any(not exact for _, exact in rss.values()):
        print("* the server had stopped before that many rooms were seen finished: its last sample")
    peak = max((s.rss_mb for s in samples if s.rss_mb is not None), default=None)
    print(f"peak server RSS {peak:.0f} MB over {len(samples)} samples" if peak else "no server RSS sampled")
    print(f"PostgreSQL after both runs: database {db_bytes / 2**20:.0f} MB, {task_runs} task runs, "
          f"{flow_runs} flow runs")

    compute1 = sum(per_room)
    overhead1 = (first["seconds"] - compute1 / w) / n
    low, high = rss[marks[0]][0], rss[marks[-1]][0]
    growth = None if low is None or high is None else high - low
    share = rerun["seconds"] / first["seconds"]
    in_flight = first.get("max_in_flight")
    rows = [
        ("rooms finished (first run)", f"{first['scenes'] - first['failed']} of {n}", "every room",
         verdict(first["failed"] == 0 and first["scenes"] == n)),
        ("failures (first, rerun)", f"{first['failed']}, {rerun['failed']}", "0",
         verdict(first["failed"] == 0 and rerun["failed"] == 0)),
        ("rooms/min (first run)", f"{60 * n / first['seconds']:.1f}", "—", ""),
        ("overhead per room", f"{overhead1:.3f} s", f"≤ {TARGET_OVERHEAD_S} s", verdict(overhead1 <= TARGET_OVERHEAD_S)),
        (f"server RSS growth {marks[0]}→{marks[-1]} rooms", "—" if growth is None else f"{growth:+.0f} MB",
         f"≤ {TARGET_GROWTH_MB:.0f} MB", "" if growth is None else verdict(growth <= TARGET_GROWTH_MB)),
        ("room task runs in flight (max)", "not recorded" if in_flight is None else
         f"{in_flight}" + (f" (window {first['window']})" if "window" in first else ""), "—", ""),
        ("cached rerun", f"{rerun['seconds']:.1f} s = {100 * share:.1f} % of {first['seconds']:.1f} s",
         f"≤ {100 * TARGET_RERUN_SHARE:.0f} %", verdict(share <= TARGET_RERUN_SHARE)),
        ("rerun all cache hits", "yes" if all(v["computed"] == 0 for v in rerun["stages"].values()) else
         f"no: {rerun['stages']}", "yes", verdict(all(v["computed"] == 0 for v in rerun["stages"].values()))),
    ]
    print(f"\n{'measure':<34}{'measured':>34}{'target':>14}{'':>8}")
    for name, measured, target, mark in rows:
        print(f"{name:<34}{measured:>34}{target:>14}{mark:>8}")
    if args.keep:
        print(f"\nrooms, outputs, caches and logs: {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
