"""What the stages of one sequence share inside one process: the job, the stage store, the preprocessed
scene, the loaded models and the per-scene helpers built from them (planner, scene surface, torch SDF).

`populate` makes one `StageContext` and runs every stage in it (models given, scene kept from the
preprocess stage, results in a `MemoryStore`). A Prefect stage task makes a fresh one per call: the scene
then comes from the shared scene cache and the models from `cached_pipeline_models`, both kept per
process so a worker loads each once.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from scenemotion.completion.context import SceneSurface
from scenemotion.errors import CacheCorruptError
from scenemotion.geometry.cache import SceneCache
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.regions import region_scene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.io.fetch import local_copy
from scenemotion.pipeline.models import PipelineModels, cached_pipeline_models
from scenemotion.pipeline.request import RoomJob, SequenceJob
from scenemotion.pipeline.results import SampleFailure, SampleResult
from scenemotion.pipeline.store import MemoryStore, StageStore, Store
from scenemotion.planning.plan import Planner

#: (stage, sample index): called as each sample's stage starts (the CLI prints progress with it)
SampleCallback = Callable[[str, int], None]

_SCENES: dict[tuple[str, str, str], PreprocessedScene] = {}
_SCENES_LOCK = threading.Lock()


def cached_scene(cache: str, scene_sha256: str, job: SequenceJob) -> PreprocessedScene:
    """The preprocessed scene from the shared scene cache (the last 2 scenes are kept in this process)."""
    key = (cache, scene_sha256, job.config.preprocess.digest())
    with _SCENES_LOCK:
        hit = _SCENES.get(key)
    if hit is not None:
        return hit
    pre = SceneCache(cache).load(scene_sha256, job.config.preprocess)
    if pre is None:
        raise CacheCorruptError(f"scene cache entry of {job.scene} (sha256 {scene_sha256[:12]}…) is missing under "
                                f"{cache}; run the flow again to preprocess it")
    with _SCENES_LOCK:
        while len(_SCENES) >= 2:
            _SCENES.pop(next(iter(_SCENES)))
        _SCENES[key] = pre
    return pre


def scene_file(room: RoomJob) -> Path:
    """A local mesh file of the room: the scene itself, a download of it, or its region cut from a house."""
    local = local_copy(room.scene, room.scratch)
    if room.region is None or room.region.index is None or room.region.house is None:
        return local
    return region_scene(local, room.region.house, room.region.index, room.scratch)


def store_for(job: SequenceJob) -> Store:
    """The job's stage store: the shared one under `job.room.store`, else a fresh in-memory one."""
    return StageStore(job.room.store) if job.room.store is not None else MemoryStore()


@dataclass(eq=False)
class StageContext:
    """One sequence's stages in this process (see the module docstring)."""

    job: SequenceJob
    store: Store
    models_: PipelineModels | None = None
    scene_: PreprocessedScene | None = None
    on_sample: SampleCallback | None = None
    #: seconds of what this process ran, by step ("load_models", "preprocess", "export", …)
    timings: dict[str, float] = field(default_factory=dict)
    started_at: float | None = None  #: perf_counter when the whole sequence started here (adds "total")
    merge_report: bool = False  #: rebuild `<out>/report.json` after writing this sequence's report
    samples: list[SampleResult] | None = None  #: set by the export stage
    failures: dict[int, SampleFailure] = field(default_factory=dict)  #: set by the export stage
    errors: dict[int, BaseException] = field(default_factory=dict)  #: the exceptions of failed samples, here
    report: dict[str, Any] | None = None  #: this sequence's report entry, set by the export stage

    @classmethod
    def for_job(cls, job: SequenceJob, **kw: Any) -> "StageContext":
        return cls(job, store_for(job), **kw)

    @property
    def models(self) -> PipelineModels:
        if self.models_ is None:
            self.models_ = cached_pipeline_models(self.job.config, self.job.room.checkpoints)
        return self.models_

    @property
    def scene(self) -> PreprocessedScene:
        if self.scene_ is None:
            if self.job.room.cache is None:
                raise CacheCorruptError(f"{self.job.scene}: no preprocessed scene in this process and no scene "
                                        "cache to read it from; run the preprocess stage first")
            self.scene_ = cached_scene(self.job.room.cache, self.job.scene_sha256, self.job)
        return self.scene_

    @functools.cached_property
    def planner(self) -> Planner:
        return Planner(self.scene, self.job.config.plan, mapper=self.models.mapper)

    @functools.cached_property
    def surface(self) -> SceneSurface | None:
        """Scene points for the completion networks (none for linear interpolation, which reads no scene)."""
        return SceneSurface(self.scene) if self.job.config.completion_method != "linear" else None

    @functools.cached_property
    def sdf(self) -> TorchSDF:
        return TorchSDF(self.scene.sdf)

    def result(self, stage: str) -> tuple[Any, dict[str, Any]]:
        """(value, meta) of an earlier stage of this sequence from the store."""
        return self.store.get(stage, self.job.keys[stage])

    def started(self, stage: str, k: int) -> None:
        if self.on_sample is not None:
            self.on_sample(stage, k)
