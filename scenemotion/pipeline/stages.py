"""The stage bodies of one sequence: preprocess → anchors → planning → completion → optimisation → export.

Each body takes a `StageContext`, reads the stage before it from the context's store, computes every sample
and puts its result into the store under the stage's content key. `populate` runs them in one process on a
`MemoryStore`; the Prefect tasks of `tasks/` run the very same bodies, one task per stage, on the shared
`StageStore` — so a flow's files are byte-identical to a library run. A body returns a small reference
(`StageRef`: stage, key, where the result is, seconds per sample), never the arrays.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from scenemotion.anchors.actions import check_actions
from scenemotion.anchors.sample import sample_anchors
from scenemotion.anchors.targets import resolve_targets
from scenemotion.completion.inference import anchor_states, complete_sequence
from scenemotion.errors import NoPlacementError, SampleFailuresError, ScenemotionError, UnreachableError
from scenemotion.geometry.cache import MANIFEST, SceneCache
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.ids import STAGES, derive_seed, sample_seed, stage_seed
from scenemotion.optimize.motion import optimize_sequence
from scenemotion.pipeline.context import StageContext, scene_file
from scenemotion.pipeline.outputs import write_outputs
from scenemotion.pipeline.quality import finish_sample
from scenemotion.pipeline.report import (
    ok_entry,
    read_sequence_report,
    report_path,
    sample_folder_exists,
    write_sequence_report,
)
from scenemotion.pipeline.request import SequenceJob
from scenemotion.pipeline.results import SampleFailure
from scenemotion.pipeline.store import StageStore
from scenemotion.threads import single_thread

StageRef = dict[str, Any]
#: draws of a sample's anchors before it counts as failed (a refined anchor can move out of reach)
ANCHOR_TRIES = 5


def _ref(ctx: StageContext, stage: str, uri: str, seconds: list[float] | float) -> StageRef:
    return {"stage": stage, "key": ctx.job.keys[stage], "uri": uri, "seconds": seconds}


def _per_sample(ctx: StageContext, stage: str, fn: Callable[[int, int], Any],
                upstream: list[Any] | None = None) -> tuple[list[Any], list[float]]:
    """fn(k, sample seed) for every sample on one torch thread; (results, seconds per sample).

    A sample whose `upstream` result is a `SampleFailure` is passed on as it is; a sample that raises a
    ScenemotionError becomes one (its exception kept in `ctx.errors`), and the other samples go on. When
    every sample has failed, the sequence fails: with the exception itself when there is one sample or
    all failed alike here, else with a SampleFailuresError listing each sample's error."""
    out, seconds = [], []
    with single_thread():
        for k in range(ctx.job.samples):
            if upstream is not None and isinstance(upstream[k], SampleFailure):
                out.append(upstream[k])
                seconds.append(0.0)
                continue
            ctx.started(stage, k)
            t = time.perf_counter()
            try:
                out.append(fn(k, sample_seed(ctx.job.seed, k)))
            except ScenemotionError as exc:
                out.append(SampleFailure(stage, f"{type(exc).__name__}: {exc}"))
                ctx.errors[k] = exc
            seconds.append(round(time.perf_counter() - t, 4))
    if out and all(isinstance(r, SampleFailure) for r in out):
        raise_all_failed(ctx, out)
    return out, seconds


def raise_all_failed(ctx: StageContext, failures: list[SampleFailure]) -> None:
    """Raise for a sequence none of whose samples could be made (see `_per_sample`)."""
    live = [ctx.errors[k] for k in range(len(failures)) if k in ctx.errors]
    if live and (len(live) == 1 or len({f.error for f in failures}) == 1):
        raise live[0]
    raise SampleFailuresError(f"{ctx.job.scene}: {', '.join(ctx.job.actions)}",
                              {k: f"{f.stage}: {f.error}" for k, f in enumerate(failures)})


def _save(ctx: StageContext, stage: str, result: Any, seconds: list[float]) -> StageRef:
    """Put a stage's per-sample results (with their timings) into the store; the reference to pass on,
    with the stage's key numbers (`stage_numbers`) for logs."""
    ref = _ref(ctx, stage, ctx.store.put(stage, ctx.job.keys[stage], result, {"seconds": seconds}), seconds)
    return {**ref, "numbers": stage_numbers(stage, result)}


def stage_numbers(stage: str, result: list[Any]) -> dict[str, Any]:
    """What a person checks first in a stage's per-sample results: samples made and failed, and anchors
    placed, path metres or frames — JSON-able, for one log line per stage."""
    made = [r for r in result if not isinstance(r, SampleFailure)]
    numbers: dict[str, Any] = {"samples": len(made), "failed": len(result) - len(made)}
    if stage == "anchors":
        numbers["anchors"] = int(sum(len(r.actions) for r in made))
    elif stage == "planning":
        numbers["path_m"] = round(float(sum(np.linalg.norm(np.diff(p.xy, axis=0), axis=1).sum()
                                            for paths in made for p in paths)), 2)
    elif stage in ("completion", "optimisation"):
        numbers["frames"] = int(sum(len(r.transl) for r in made))
    return numbers


def preprocess(ctx: StageContext) -> StageRef:
    """Stage 0: the scene's SDF, maps and BPS (into the scene cache when the job has one)."""
    job, t = ctx.job, time.perf_counter()
    pre = preprocess_scene(scene_file(job.room), job.config.preprocess, cache_root=job.room.cache,
                           digest=job.scene_sha256 or None)
    ctx.scene_ = pre
    seconds = round(time.perf_counter() - t, 4)
    ctx.timings["preprocess"] = seconds
    return {**_ref(ctx, "preprocess", str(pre.cache_uri or "memory"), seconds), "reused": bool(pre.cache_hit),
            "numbers": {"cache": "hit" if pre.cache_hit else "built"}}


def anchors(ctx: StageContext) -> StageRef:
    """Stage 1: one set of interaction anchors per sample, every anchor reachable from the walkable region
    the sequence uses (the largest); a sample whose refined anchors moved out of reach, or whose drawn pose
    fits no candidate place (`NoPlacementError.pose_dependent`), is drawn again with a seed derived from its
    own, up to ANCHOR_TRIES times."""
    job, pre, models = ctx.job, ctx.scene, ctx.models
    check_actions(job.actions, models.anchors.pose.actions)
    actions, targets = resolve_targets(pre, job.actions, scene_file(job.room))
    approaches = ctx.planner.approaches
    region = approaches.largest_component()

    def one(k: int, s: int) -> Any:
        base = stage_seed(s, "anchors")
        problem = ""
        for attempt in range(ANCHOR_TRIES):
            seed = base if attempt == 0 else derive_seed(base, "retry", attempt)
            try:
                drawn = sample_anchors(pre, actions, 1, seed, job.config.anchors, models=models.anchors,
                                       body=models.stage_body, scene_name=job.scene,
                                       reachable=lambda xy: approaches.reachable(xy, region), targets=targets)
            except NoPlacementError as exc:
                if not exc.pose_dependent or attempt == ANCHOR_TRIES - 1:
                    raise
                continue
            out_of_reach = [a for a, xy in zip(drawn.actions, drawn.transl[0, :, :2])
                            if approaches.find(xy, None, region) is None]
            if not out_of_reach:
                return drawn
            problem = f"the {' and '.join(out_of_reach)} anchor moved out of reach in {ANCHOR_TRIES} draws"
        raise UnreachableError(job.scene_id, ", ".join(actions), problem)

    result, seconds = _per_sample(ctx, "anchors", one)
    return _save(ctx, "anchors", result, seconds)


def planning(ctx: StageContext) -> StageRef:
    """Stage 2: one planned path between consecutive anchors, per sample."""
    anchors_, _ = ctx.result("anchors")
    planner, method = ctx.planner, ctx.job.config.plan_method
    result, seconds = _per_sample(ctx, "planning", lambda k, s: planner.plan_through(
        anchors_[k].transl[0, :, :2], anchors_[k].yaw[0], stage_seed(s, "planning"), method), anchors_)
    return _save(ctx, "planning", result, seconds)


def completion(ctx: StageContext) -> StageRef:
    """Stage 3: the completed motion through the anchors along the paths, per sample, retargeted to the
    output body when that is not the networks' (`PipelineModels.output_motion`)."""
    (anchors_, _), (paths, _) = ctx.result("anchors"), ctx.result("planning")
    pre, models, config, surface = ctx.scene, ctx.models, ctx.job.config, ctx.surface

    def one(k: int, s: int) -> Any:
        a = anchors_[k]
        states = anchor_states(a.actions, a.pose[0], a.global_orient[0], a.transl[0])
        return models.output_motion(complete_sequence(
            pre, states, paths[k], models.completion, models.anchors.pose, models.stage_body, config.completion,
            stage_seed(s, "completion"), config.completion_method, surface))

    result, seconds = _per_sample(ctx, "completion", one, paths)
    return _save(ctx, "completion", result, seconds)


def optimisation(ctx: StageContext) -> StageRef:
    """Stage 4: the motion optimisation (identity when the config turns it off), per sample."""
    motions, _ = ctx.result("completion")
    pre, body, config, sdf = ctx.scene, ctx.models.body, ctx.job.config, ctx.sdf
    held = ctx.models.held_pose(config.completion_method)
    result, seconds = _per_sample(ctx, "optimisation", lambda k, s: optimize_sequence(
        body, sdf, pre.floor, motions[k].pose, motions[k].global_orient, motions[k].transl, motions[k].anchor_frames,
        motions[k].fps, config.optim, enabled=config.optimize, held_pose=held), motions)
    return _save(ctx, "optimisation", result, seconds)


def export(ctx: StageContext) -> StageRef:
    """Stage 5: posed body and metrics of every sample (kept in `ctx.samples`) and, when the job has an
    output folder, every output file of the sequence and its report."""
    job, t = ctx.job, time.perf_counter()
    pre, models = ctx.scene, ctx.models
    results = {s: ctx.result(s) for s in ("anchors", "planning", "completion", "optimisation")}
    failures = {k: f for k, f in enumerate(results["optimisation"][0]) if isinstance(f, SampleFailure)}
    with single_thread():
        samples = []
        for k in range(job.samples):
            if k in failures:
                continue
            ctx.started("export", k)
            samples.append(finish_sample(pre, k, sample_seed(job.seed, k), results["anchors"][0][k],
                                         results["planning"][0][k], results["completion"][0][k],
                                         results["optimisation"][0][k], job.config, models,
                                         {s: results[s][1]["seconds"][k] for s in results}))
    t_write = time.perf_counter()
    if job.out is not None:
        samples = write_outputs(job.out, scene_file(job.room), job.scene_id,  # type: ignore[arg-type]
                                job.sequence_id, job.actions, job.seed, samples, pre, job.config, models.body)
    ctx.timings["export"] = time.perf_counter() - t_write  # writing the files (body and metrics: per sample)
    if ctx.started_at is not None:
        ctx.timings["total"] = time.perf_counter() - ctx.started_at
    digests = {"scene_sha256": pre.scene_digest, "config": job.config.digest(), "checkpoints": dict(models.digests)}
    ctx.report = ok_entry(job, digests, ctx.timings, bool(pre.cache_hit), samples,
                          {k: (sample_seed(job.seed, k), f) for k, f in failures.items()})
    where = str(write_sequence_report(job, ctx.report, merge=ctx.merge_report)) if job.out is not None else "memory"
    ctx.samples, ctx.failures = samples, failures
    numbers = {"samples": len(samples), "failed": len(failures),
               "frames": int(sum(len(smp.final.transl) for smp in samples))}
    if samples:
        numbers["non_collision"] = round(float(np.mean([smp.metrics["non_collision"] for smp in samples])), 4)
    return {**_ref(ctx, "export", where, round(time.perf_counter() - t, 4)), "numbers": numbers}


BODIES: dict[str, Callable[[StageContext], StageRef]] = {
    "preprocess": preprocess, "anchors": anchors, "planning": planning, "completion": completion,
    "optimisation": optimisation, "export": export}
assert tuple(BODIES) == STAGES


def result_exists(stage: str, job: SequenceJob) -> bool:
    """Whether the stage's result for `job` is in the shared stores (for a collection: a rerun, or a cache
    entry whose files are gone). Always False for a job without a stage store (`populate`)."""
    room = job.room
    if room.store is None:
        return False
    if stage == "preprocess":
        if room.cache is None:
            return False
        cache = SceneCache(room.cache)
        return bool(cache.fs.exists(f"{cache.entry(job.scene_sha256, job.config.preprocess.digest())}/{MANIFEST}"))
    if stage == "export":
        doc = read_sequence_report(job) if job.out is not None else None
        if doc is None:
            return False
        folders = [s["folder"] for s in doc.get("samples", []) if s.get("folder")]
        made = job.samples - len(doc.get("failed_samples", []))
        return (doc.get("status") in ("ok", "partial") and doc.get("stage_keys", {}).get("export") == job.keys["export"]
                and len(folders) == made and all(sample_folder_exists(job, f) for f in folders))
    return StageStore(room.store).exists(stage, job.keys[stage])


def run_stage(stage: str, ctx: StageContext, exists: bool = False) -> StageRef:
    """Run one stage body; when the caller found its result in the stores (`exists`, see `result_exists`), the
    reference to it instead, marked `reused` (a rerun is cheap even when Prefect has no record of it).
    Preprocessing always runs: on a cached scene it is the cache read that the later stages need."""
    if exists and stage != "preprocess":
        where = str(report_path(ctx.job)) if stage == "export" else ctx.store.uri(stage, ctx.job.keys[stage])
        return {**_ref(ctx, stage, where, 0.0), "reused": True}
    return BODIES[stage](ctx)
