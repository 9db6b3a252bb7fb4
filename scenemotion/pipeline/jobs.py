"""One unit of populate work as data — a scene, an action sequence, K samples — and its stage keys.

A `SequenceJob` is what a worker needs to run any stage of one sequence: where the scene, the scene
cache, the stage store and the outputs are (paths or fsspec URIs), the config, and the sha256 of every
checkpoint. `stage_keys` turns it into one content key per stage, chained: a stage's key covers its
own inputs and the key of the stage before it, so a changed checkpoint changes the key of the stage
that reads it and of every stage downstream, and nothing upstream.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from scenemotion.config import PopulateConfig, _Config
from scenemotion.digest import sha256_json
from scenemotion.pipeline.artifacts import stage_key
from scenemotion.pipeline.models import STAGE_CHECKPOINTS
from scenemotion.pipeline.populate import sequence_id

#: the stages of a sequence in order; each depends on the one before it
STAGES = ("preprocess", "anchors", "planning", "completion", "optimisation", "export")

#: bump a stage's version when its code gives other results for the same inputs (reprocesses it and all after)
STAGE_VERSIONS = {"preprocess": 1, "anchors": 1, "planning": 1, "completion": 1, "optimisation": 1, "export": 1}


def config_digest(config: _Config, drop: tuple[str, ...] = ("checkpoint_dir",)) -> str:
    """Digest of a stage config without where its checkpoints live (their contents enter keys as sha256s)."""
    values = {k: v for k, v in config.to_dict().items() if k not in drop}
    return sha256_json({"config": type(config).__name__, "schema": config.SCHEMA_VERSION, **values})[:16]


@dataclass(frozen=True)
class SequenceJob:
    """Populate `actions` in `scene` with `n_samples` people (seed `seed`), every stage through the stores."""

    scene: str  #: mesh path or fsspec URI
    scene_id: str
    actions: tuple[str, ...]
    seed: int
    n_samples: int
    config: PopulateConfig
    store: str  #: stage-result root (folder or fsspec URI), shared by every worker
    cache: str  #: scene-cache root (folder or fsspec URI), shared by every worker
    out: str  #: output folder of the populate files
    scratch: str  #: local folder of this machine for downloaded inputs
    checkpoints: dict[str, str] = field(default_factory=dict)  #: model name → sha256 of its checkpoint

    @property
    def sequence_id(self) -> str:
        return sequence_id(self.actions, self.seed)

    def used_checkpoints(self, stage: str) -> dict[str, str]:
        return {m: self.checkpoints[m] for m in STAGE_CHECKPOINTS.get(stage, ()) if m in self.checkpoints}


def stage_keys(job: SequenceJob, scene_sha256: str) -> dict[str, str]:
    """stage → content key of its result for this job (see the module docstring)."""
    c = job.config
    body = config_digest(c.body)
    own: dict[str, dict[str, Any]] = {
        "preprocess": {"scene_sha256": scene_sha256, "config": config_digest(c.preprocess)},
        "anchors": {"actions": list(job.actions), "seed": int(job.seed), "samples": int(job.n_samples),
                    "config": config_digest(c.anchors), "body": body},
        "planning": {"config": config_digest(c.plan), "method": c.plan_method},
        "completion": {"config": config_digest(c.completion), "method": c.completion_method, "body": body},
        "optimisation": {"config": config_digest(c.optim), "enabled": bool(c.optimize), "body": body},
        "export": {"out": str(job.out), "scene_id": job.scene_id, "export_vertices": bool(c.export_vertices),
                   "preview": bool(c.preview), "glb": bool(c.glb), "up": c.preprocess.up},
    }
    keys: dict[str, str] = {}
    previous = None
    for stage in STAGES:
        keys[stage] = stage_key(stage, STAGE_VERSIONS[stage], previous=previous, checkpoints=job.used_checkpoints(stage),
                                **own[stage])
        previous = keys[stage]
    return keys
