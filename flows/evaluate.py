"""`evaluate`: the paper's evaluation (`scenemotion evaluate`) fanned out one room per unit of work on Dask,
like `populate_collection`. Each room's part is a cached task (key: the evaluation settings digest, the
room mesh's sha256 and every checkpoint's sha256), so a rerun after changing nothing is all cache hits,
and after retraining one model every room is evaluated again. A room that fails is listed in
results.json and the others are pooled; the flow then ends Failed saying how many failed."""

from __future__ import annotations

import dataclasses
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from prefect import flow, task
from prefect.states import Completed, Failed, State

from flows.collection import default_cache, start_workers
from flows.runtime import ApiServer, dask_runner, run_on_dask
from scenemotion.geometry.scene import scene_digest
from scenemotion.digest import sha256_file
from scenemotion.evaluation import EvalSettings, RoomSpec, aggregate, evaluate_reference, evaluate_room, \
    resolve_rooms, write_results
from scenemotion.evaluation.report import write_part
from scenemotion.pipeline.models import checkpoint_digests
from tasks.common import digest_key, fresh


def eval_settings(quick: bool = False, samples: int | None = None, checkpoints: str | None = None,
                  seed: int = 0) -> EvalSettings:
    """The settings `scenemotion evaluate` builds from its flags."""
    settings = (EvalSettings.quick() if quick else EvalSettings()).replace(seed=seed)
    if samples is not None:
        settings = settings.with_samples(samples)
    return settings.with_checkpoints(checkpoints) if checkpoints else settings


def _models_used(settings: EvalSettings) -> dict[str, str]:
    return checkpoint_digests(dataclasses.replace(settings.pipeline, plan_method="neural", completion_method="ours"))


def _room_inputs(room: RoomSpec) -> list[str | None]:
    """Digests of everything a room's part reads: mesh + labels sidecar, furniture layout, its corpus."""
    furniture = sha256_file(room.furniture) if room.furniture and Path(room.furniture).is_file() else None
    corpus = Path(room.corpus) / "manifest.json" if room.corpus else None
    return [scene_digest(room.mesh), furniture, sha256_file(corpus) if corpus and corpus.is_file() else None]


def _part_key(_ctx: Any, p: dict[str, Any]) -> str:
    room: RoomSpec = p["room"]
    return digest_key("eval", p["settings"].digest(), _room_inputs(room), p["checkpoints"], room.room_id,
                      p["stats_dir"])


def _part_files(stats_dir: str, name: str, settings: EvalSettings) -> list[Path]:
    """The files a cached part refers to (its statistics exist only when Table 3 is measured)."""
    return [Path(stats_dir) / f"{name}.part.json"] + \
        ([Path(stats_dir) / f"{name}.stats.npz"] if "motion" in settings.tables else [])


@task(name="evaluate-room", task_run_name="evaluate-{room.room_id}", persist_result=True, cache_key_fn=_part_key)
def room_part(room: RoomSpec, settings: EvalSettings, stats_dir: str, cache: str,
              checkpoints: dict[str, str]) -> dict[str, Any]:
    """One room's part of every table (and its statistics file in `stats_dir`)."""
    part = evaluate_room(room, settings, stats_dir=stats_dir, cache_root=cache)
    write_part(part, Path(stats_dir) / f"{room.room_id}.part.json")
    return part


@task(name="evaluate-reference", persist_result=True,
      cache_key_fn=lambda _c, p: digest_key("eval-ref", p["settings"].digest(), p["corpus_digest"], p["stats_dir"]))
def reference_part(corpus: str, corpus_digest: str, settings: EvalSettings, stats_dir: str, cache: str) -> dict:
    """The corpus' train frames against its test frames: the FD floor of Table 3."""
    part = evaluate_reference(corpus, settings, stats_dir=stats_dir, cache_root=cache)
    write_part(part, Path(stats_dir) / "reference.part.json")
    return part


def _safe(fn: Callable[[], dict[str, Any]]) -> tuple[dict[str, Any] | None, str | None]:
    try:
        return fn(), None
    except Exception as exc:  # noqa: BLE001 — one room's failure is reported, the others are pooled
        return None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"


@flow(name="evaluate", task_runner=dask_runner(), log_prints=True)
def evaluate(rooms: str = "test", corpus: str = "corpus", out: str = "eval", samples: int | None = None,
             quick: bool = False, cache: str | None = None, checkpoints: str | None = None, seed: int = 0) -> State:
    """results.json, RESULTS.md and plots/ in `out` for `rooms` ("test": the corpus' test split, or a folder)."""
    settings = eval_settings(quick, samples, checkpoints, seed)
    specs = resolve_rooms(rooms, corpus)
    out_dir = Path(out).resolve()
    stats_dir = str(out_dir / "rooms")
    cache = cache or default_cache()
    startup = start_workers()
    t0 = time.perf_counter()
    digests = _models_used(settings)
    futures = [fresh(room_part, *_part_files(stats_dir, r.room_id, settings)).submit(r, settings, stats_dir, cache, digests)
               for r in specs]
    corpora = sorted({r.corpus for r in specs if r.corpus})
    ref = None
    if corpora and "motion" in settings.tables:
        manifest = Path(corpora[0]) / "manifest.json"
        ref = fresh(reference_part, *_part_files(stats_dir, "reference", settings)).submit(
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
    results = aggregate(parts)
    results.update(failed_rooms=failed, total_wall_s=time.perf_counter() - t0, startup_s=startup,
                   command=f"flows.evaluate.evaluate(rooms={rooms!r}, samples={samples}, quick={quick}, seed={seed})")
    write_results(results, out_dir)
    if failed:
        return Failed(message=f"{len(failed)} of {len(specs)} rooms failed ({', '.join(failed)}); see results.json")
    return Completed(message=f"{len(specs)} rooms evaluated → {out_dir / 'RESULTS.md'}")


def run_evaluate(workers: int | None = None, dask_address: str | None = None, keep_server: bool = False,
                 on_server: Callable[[ApiServer], None] | None = None, **params: Any) -> State:
    """`evaluate(**params)` on Dask with a Prefect API its workers reach (see `flows.collection.run_collection`)."""
    return run_on_dask(evaluate, params, workers, dask_address, keep_server, on_server)
