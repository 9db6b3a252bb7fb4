"""Each stage of a `SequenceJob`, run on its own: read the stage before from the stores, compute, write.

These are the bodies of the Prefect tasks in `tasks/` (which add caching and retries); they give the
same numbers as `populate` because they call the same stage functions with the same seeds. A stage
returns a small reference (`StageRef` dict: stage, key, where the result is, seconds per sample) —
never the arrays — so results cross machines through the shared stores, not through the scheduler.
"""

from __future__ import annotations

import functools
import json
import threading
import time
from pathlib import Path
from typing import Any, Callable

from scenemotion.anchors.actions import check_actions
from scenemotion.completion.context import SceneSurface
from scenemotion.errors import CacheCorruptError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.io.scene_cache import MANIFEST, SceneCache
from scenemotion.pipeline.artifacts import StageStore, local_copy
from scenemotion.pipeline.jobs import SequenceJob
from scenemotion.pipeline.models import PipelineModels, cached_pipeline_models
from scenemotion.pipeline.outputs import sequence_folder, write_sequence_report
from scenemotion.pipeline.populate import finish_sample, report_entry, sample_seed, sequence_base, stage_seed, \
    write_outputs
from scenemotion.pipeline.stages import run_anchors, run_completion, run_optimisation, run_planning
from scenemotion.planning.plan import Planner
from scenemotion.threads import single_thread

StageRef = dict[str, Any]

_SCENES: dict[tuple[str, str, str], PreprocessedScene] = {}
_SCENES_LOCK = threading.Lock()


def scene_of(job: SequenceJob, scene_sha256: str) -> PreprocessedScene:
    """The preprocessed scene from the shared scene cache (kept in memory for the last 2 scenes of this process)."""
    key = (job.cache, scene_sha256, job.config.preprocess.digest())
    with _SCENES_LOCK:
        hit = _SCENES.get(key)
    if hit is not None:
        return hit
    pre = SceneCache(job.cache).load(scene_sha256, job.config.preprocess)
    if pre is None:
        raise CacheCorruptError(f"scene cache entry of {job.scene} (sha256 {scene_sha256[:12]}…) is missing under "
                                f"{job.cache}; run the flow again to preprocess it")
    with _SCENES_LOCK:
        while len(_SCENES) >= 2:
            _SCENES.pop(next(iter(_SCENES)))
        _SCENES[key] = pre
    return pre


def _models(job: SequenceJob) -> PipelineModels:
    return cached_pipeline_models(job.config, job.checkpoints)


def _per_sample(job: SequenceJob, fn: Callable[[int, int], Any]) -> tuple[list[Any], list[float]]:
    """fn(k, sample seed) for every sample on one torch thread; (results, seconds per sample)."""
    out, seconds = [], []
    with single_thread():
        for k in range(job.n_samples):
            t = time.perf_counter()
            out.append(fn(k, sample_seed(job.seed, k)))
            seconds.append(round(time.perf_counter() - t, 4))
    return out, seconds


def _ref(stage: str, key: str, uri: str, seconds: list[float] | float) -> StageRef:
    return {"stage": stage, "key": key, "uri": uri, "seconds": seconds}


def _save(store: StageStore, stage: str, keys: dict[str, str], result: Any, seconds: list[float]) -> StageRef:
    """Put a stage's per-sample results (with their timings) into the store; the reference tasks pass on."""
    return _ref(stage, keys[stage], store.put(stage, keys[stage], result, {"seconds": seconds}), seconds)


def _reusing(stage: str) -> Callable[[Callable[..., StageRef]], Callable[..., StageRef]]:
    """Skip the stage when its result is already in the stores under its key (marked `reused`): a rerun
    is cheap even when Prefect has no cache record of it (another state folder, a run killed between
    writing a result and recording it)."""

    def wrap(fn: Callable[..., StageRef]) -> Callable[..., StageRef]:
        @functools.wraps(fn)
        def run(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
            if result_exists(stage, job, keys, scene_sha256):
                where = (str(sequence_folder(Path(job.out), job.scene_id, job.sequence_id) / "report.json")
                         if stage == "export" else StageStore(job.store).uri(stage, keys[stage]))
                return {**_ref(stage, keys[stage], where, 0.0), "reused": True}
            return fn(job, keys, scene_sha256)

        return run

    return wrap


def preprocess(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 0: the scene's SDF, maps and BPS into the shared scene cache."""
    t = time.perf_counter()
    pre = preprocess_scene(local_copy(job.scene, job.scratch), job.config.preprocess, cache_root=job.cache)
    if pre.scene_digest != scene_sha256:
        raise CacheCorruptError(f"scene {job.scene} changed while it was being processed; run the flow again")
    return {**_ref("preprocess", keys["preprocess"], str(pre.cache_uri), round(time.perf_counter() - t, 4)),
            "reused": bool(pre.cache_hit)}


@_reusing("anchors")
def anchors(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 1: one set of anchors per sample."""
    pre, models = scene_of(job, scene_sha256), _models(job)
    actions = check_actions(job.actions, models.anchors.pose.actions)
    result, seconds = _per_sample(job, lambda k, s: run_anchors(pre, actions, stage_seed(s, "anchors"), job.config,
                                                                models, job.scene))
    return _save(StageStore(job.store), "anchors", keys, result, seconds)


@_reusing("planning")
def planning(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 2: one planned path between consecutive anchors, per sample."""
    pre, models, store = scene_of(job, scene_sha256), _models(job), StageStore(job.store)
    anchors_, _ = store.get("anchors", keys["anchors"])
    planner = Planner(pre, job.config.plan, mapper=models.mapper)
    result, seconds = _per_sample(job, lambda k, s: run_planning(planner, anchors_[k], stage_seed(s, "planning"),
                                                                 job.config))
    return _save(store, "planning", keys, result, seconds)


@_reusing("completion")
def completion(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 3: the completed motion through the anchors along the paths, per sample."""
    pre, models, store = scene_of(job, scene_sha256), _models(job), StageStore(job.store)
    anchors_, _ = store.get("anchors", keys["anchors"])
    paths, _ = store.get("planning", keys["planning"])
    surface = SceneSurface(pre) if job.config.completion_method != "linear" else None
    result, seconds = _per_sample(job, lambda k, s: run_completion(pre, anchors_[k], paths[k],
                                                                   stage_seed(s, "completion"), job.config, models,
                                                                   surface))
    return _save(store, "completion", keys, result, seconds)


@_reusing("optimisation")
def optimisation(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 4: the motion optimisation (identity when the config turns it off), per sample."""
    pre, models, store = scene_of(job, scene_sha256), _models(job), StageStore(job.store)
    motions, _ = store.get("completion", keys["completion"])
    sdf = TorchSDF(pre.sdf)
    result, seconds = _per_sample(job, lambda k, s: run_optimisation(pre, motions[k], job.config, models, sdf))
    return _save(store, "optimisation", keys, result, seconds)


@_reusing("export")
def export(job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> StageRef:
    """Stage 5: body, metrics and every output file of the sequence (as `populate` writes them)."""
    t = time.perf_counter()
    pre, models, store = scene_of(job, scene_sha256), _models(job), StageStore(job.store)
    results = {s: store.get(s, keys[s]) for s in ("anchors", "planning", "completion", "optimisation")}
    with single_thread():
        samples = [finish_sample(pre, k, sample_seed(job.seed, k), results["anchors"][0][k],
                                 results["planning"][0][k], results["completion"][0][k],
                                 results["optimisation"][0][k], job.config, models,
                                 {s: results[s][1]["seconds"][k] for s in results})
                   for k in range(job.n_samples)]
    out = Path(job.out)
    samples = write_outputs(out, Path(local_copy(job.scene, job.scratch)), job.scene_id, job.sequence_id,
                            job.actions, job.seed, samples, pre, job.config, models)
    base = sequence_base(job.scene, job.actions, job.seed, job.n_samples, job.config)
    digests = {"scene_sha256": scene_sha256, "config": job.config.digest(), "checkpoints": dict(models.digests)}
    timings = {"export": time.perf_counter() - t}
    entry = report_entry(base, digests, timings, True, samples, out)
    entry["stage_keys"] = dict(keys)
    path = write_sequence_report(out, job.scene_id, job.sequence_id, entry, merge=False)  # merged by the flow
    return _ref("export", keys["export"], str(path), round(time.perf_counter() - t, 4))


RUNNERS: dict[str, Callable[[SequenceJob, dict[str, str], str], StageRef]] = {
    "preprocess": preprocess, "anchors": anchors, "planning": planning, "completion": completion,
    "optimisation": optimisation, "export": export}


def result_exists(stage: str, job: SequenceJob, keys: dict[str, str], scene_sha256: str) -> bool:
    """Whether the files a cached stage result points at are still there (else its cache entry is stale)."""
    if stage == "preprocess":
        cache = SceneCache(job.cache)
        return bool(cache.fs.exists(f"{cache.entry(scene_sha256, job.config.preprocess.digest())}/{MANIFEST}"))
    if stage == "export":
        report = sequence_folder(Path(job.out), job.scene_id, job.sequence_id) / "report.json"
        try:
            doc = json.loads(report.read_text())
        except (OSError, json.JSONDecodeError):
            return False
        folders = [Path(job.out) / s["folder"] for s in doc.get("samples", []) if s.get("folder")]
        return (doc.get("status") == "ok" and doc.get("stage_keys", {}).get("export") == keys["export"]
                and len(folders) == job.n_samples and all(f.is_dir() for f in folders))
    return StageStore(job.store).exists(stage, keys[stage])
