"""`evaluate`: the paper's evaluation (`scenemotion evaluate`) fanned out one room per unit of work on Dask,
like `populate_collection`. Each room's part is a cached task (key: the evaluation settings digest, the
room mesh's sha256 and every checkpoint's sha256), so a rerun after changing nothing is all cache hits,
and after retraining one model every room is evaluated again. A room that fails is listed in
results.json and the others are pooled; the flow then ends Failed saying how many failed."""

from __future__ import annotations

import time
import traceback
from pathlib import Path
from typing import Any, Callable

from prefect import flow
from prefect.states import Completed, Failed, State

from flows.common import start_workers
from flows.runtime import ApiServer, dask_runner, run_on_dask
from scenemotion.digest import sha256_file
from scenemotion.evaluation import EvalSettings, aggregate, resolve_rooms, write_results
from scenemotion.evaluation.room_eval import evaluate_gait_reference
from scenemotion.geometry.cache import default_cache_root
from tasks.common import fresh
from tasks.evaluate import models_used, part_files, reference_part, room_part


def eval_settings(quick: bool = False, samples: int | None = None, checkpoints: str | None = None,
                  seed: int = 0, tables: str | None = None) -> EvalSettings:
    """The settings `scenemotion evaluate` builds from its flags."""
    settings = (EvalSettings.quick() if quick else EvalSettings()).replace(seed=seed)
    if samples is not None:
        settings = settings.with_samples(samples)
    if tables:
        settings = settings.replace(tables=tuple(t.strip() for t in tables.split(",") if t.strip()))
    return settings.with_checkpoints(checkpoints) if checkpoints else settings


def _safe(fn: Callable[[], dict[str, Any]]) -> tuple[dict[str, Any] | None, str | None]:
    try:
        return fn(), None
    except Exception as exc:  # noqa: BLE001 — one room's failure is reported, the others are pooled
        return None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"


@flow(name="evaluate", task_runner=dask_runner(), log_prints=True)
def evaluate(rooms: str = "test", corpus: str = "corpus", out: str = "eval", samples: int | None = None,
             quick: bool = False, cache: str | None = None, checkpoints: str | None = None, seed: int = 0,
             tables: str | None = None) -> State:
    """results.json, RESULTS.md and plots/ in `out` for `rooms` ("test": the corpus' test split, "unseen[:N]",
    or a folder)."""
    settings = eval_settings(quick, samples, checkpoints, seed, tables)
    out_dir = Path(out).resolve()
    specs = resolve_rooms(rooms, corpus, build_dir=out_dir / "unseen_rooms")
    stats_dir = str(out_dir / "rooms")
    cache = cache or default_cache_root()
    startup = start_workers()
    t0 = time.perf_counter()
    digests = models_used(settings)
    futures = [fresh(room_part, *part_files(stats_dir, r.room_id, settings)).submit(r, settings, stats_dir, cache, digests)
               for r in specs]
    corpora = sorted({r.corpus for r in specs if r.corpus})
    ref = None
    if corpora and "motion" in settings.tables:
        manifest = Path(corpora[0]) / "manifest.json"
        ref = fresh(reference_part, *part_files(stats_dir, "reference", settings)).submit(
            corpora[0], sha256_file(manifest), settings, stats_dir, cache)
    parts, failed = [], {}
    for room, fut in zip(specs, futures):
        part, error = _safe(fut.result)
        if part is None:
            failed[room.room_id] = error
        else:
            parts.append(part)
    if ref is not None:
        part, error = _safe(ref.result)
        if part is not None:
            parts.append(part)
        else:
            failed["reference"] = error
    if not parts or all(p.get("kind") == "reference" for p in parts):
        return Failed(message=f"every room failed: {', '.join(failed)}")
    if "plausibility" in settings.tables:  # a few seconds: the CMU clips and the corpus walks, in the flow
        parts.append(evaluate_gait_reference(corpora[0] if corpora else corpus, settings))
    results = aggregate(parts)
    results.update(failed_rooms=failed, total_wall_s=time.perf_counter() - t0, startup_s=startup,
                   command=f"flows.evaluate.evaluate(rooms={rooms!r}, samples={samples}, quick={quick}, seed={seed}, "
                           f"tables={tables!r})")
    write_results(results, out_dir)
    if failed:
        return Failed(message=f"{len(failed)} of {len(specs)} rooms failed ({', '.join(failed)}); see results.json")
    return Completed(message=f"{len(specs)} rooms evaluated → {out_dir / 'RESULTS.md'}")


def run_evaluate(workers: int | None = None, dask_address: str | None = None, keep_server: bool = False,
                 on_server: Callable[[ApiServer], None] | None = None, **params: Any) -> State:
    """`evaluate(**params)` on Dask with a Prefect API its workers reach (see `flows.collection.run_collection`)."""
    return run_on_dask(evaluate, params, workers, dask_address, keep_server, on_server)
