"""Every trained model `populate` needs, loaded once and passed to each stage, with their checkpoint digests."""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from torch import Tensor

from scenemotion.anchors.checkpoints import POSE_MODEL, REFINER_MODEL, TRAIN_HINT, AnchorModels, load_models
from scenemotion.body import body_from_config, load_body
from scenemotion.body.base import BodyModel
from scenemotion.completion.checkpoints import checkpoint_path, load_completion
from scenemotion.completion.inference import CompletedMotion
from scenemotion.completion.model import MotionCompletion
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig
from scenemotion.digest import sha256_file, sha256_json
from scenemotion.errors import CheckpointError
from scenemotion.io.checkpoints import resolve_checkpoint_dir
from scenemotion.planning.mapper import MODEL as MAPPER_MODEL
from scenemotion.planning.mapper import NeuralMapper, load_mapper

#: which checkpoints each stage reads: their sha256s enter that stage's cache key
STAGE_CHECKPOINTS: dict[str, tuple[str, ...]] = {
    "anchors": (POSE_MODEL, REFINER_MODEL),
    "planning": (MAPPER_MODEL,),
    "completion": ("completion", POSE_MODEL),  # intermediate walk anchors come from the pose CVAE
}


@dataclass
class PipelineModels:
    """The body and the networks of stages 1–3; `digests` (model name → sha256 of its checkpoint) enter cache keys.

    `body` is the body of the outputs, the optimisation and the metrics; `network_body` the one whose pose
    code the networks speak (Anny), used by stages 1 and 3, whose result `retarget` maps onto `body` when
    they differ (`--body smplx`: `body.smplx_retarget`)."""

    body: BodyModel
    anchors: AnchorModels
    mapper: NeuralMapper | None
    completion: MotionCompletion | None
    digests: dict[str, str]
    network_body: BodyModel | None = None  #: None: `body` itself
    retarget: Callable[..., tuple] | None = None  #: (pose, global_orient, transl) of network_body -> of body

    @property
    def stage_body(self) -> BodyModel:
        """The body stages 1 and 3 pose (the networks' training body)."""
        return self.network_body if self.network_body is not None else self.body

    def held_pose(self, completion_method: str) -> Tensor | None:
        """`(D,)` bool: the pose code features of `body` the optimiser holds in motions completed by
        `completion_method` (those no training motion of the completion networks varied); None for linear
        interpolation (no network made its motion), without a completion network, or when `body` is not its body."""
        if completion_method == "linear" or self.completion is None or self.retarget is not None:
            return None
        return self.completion.static_pose_features()

    def output_motion(self, motion: CompletedMotion) -> CompletedMotion:
        """A completed motion of `stage_body` as a motion of `body` (itself when they are the same)."""
        if self.retarget is None:
            return motion
        pose, orient, transl = self.retarget(motion.pose, motion.global_orient, motion.transl)
        return dataclasses.replace(motion, pose=pose, global_orient=orient, transl=transl)


def load_pipeline_models(config: PopulateConfig = DEFAULT_POPULATE) -> PipelineModels:
    """Load only what `config` uses: the Neural Mapper for `plan_method="neural"`, the completion
    networks unless `completion_method="linear"`. A missing checkpoint raises CheckpointError."""
    body = body_from_config(config.body)
    network_body, retarget = None, None
    if body.name != "anny":  # the networks were trained on Anny's pose code: run them there, retarget after
        from scenemotion.body.smplx_retarget import retarget_to_smplx

        network_body = load_body("anny", config.body.topology, phenotype=config.body.phenotype())
        retarget = retarget_to_smplx(network_body, body)
    anchors = load_models(config.anchors.checkpoint_dir, refiner=config.anchors.refiner)
    digests = dict(anchors.digests or {})
    mapper = None
    if config.plan_method == "neural":
        mapper, sha = load_mapper(config.plan.checkpoint_dir)
        digests["neural_mapper"] = sha
    completion = None
    if config.completion_method != "linear":
        completion, sha = load_completion(config.completion.checkpoint_dir)
        digests["completion"] = sha
    return PipelineModels(body=body, anchors=anchors, mapper=mapper, completion=completion, digests=digests,
                          network_body=network_body, retarget=retarget)


def checkpoint_files(config: PopulateConfig = DEFAULT_POPULATE) -> dict[str, Path]:
    """model name → checkpoint file of every network `config` uses (the same set `load_pipeline_models` loads)."""
    anchors_dir = resolve_checkpoint_dir(config.anchors.checkpoint_dir)
    files = {POSE_MODEL: anchors_dir / f"{POSE_MODEL}.pt"}
    if config.anchors.refiner:
        files[REFINER_MODEL] = anchors_dir / f"{REFINER_MODEL}.pt"
    if config.plan_method == "neural":
        files[MAPPER_MODEL] = resolve_checkpoint_dir(config.plan.checkpoint_dir) / f"{MAPPER_MODEL}.pt"
    if config.completion_method != "linear":
        files["completion"] = checkpoint_path(config.completion.checkpoint_dir)
    return files


def checkpoint_digests(config: PopulateConfig = DEFAULT_POPULATE) -> dict[str, str]:
    """model name → sha256 of its checkpoint file, without loading it (equal to `PipelineModels.digests`)."""
    digests = {}
    for name, path in checkpoint_files(config).items():
        if not path.is_file():
            raise CheckpointError(path, "checkpoint not found", TRAIN_HINT if name in (POSE_MODEL, REFINER_MODEL)
                                  else "train it with `make train` (see README)")
        digests[name] = sha256_file(path)
    return digests


_CACHE: dict[str, PipelineModels] = {}
_CACHE_LOCK = threading.Lock()


def cached_pipeline_models(config: PopulateConfig, digests: dict[str, str]) -> PipelineModels:
    """`load_pipeline_models(config)`, loaded once per process for the same checkpoint contents and body.

    Workers run many stage tasks; loading the networks for each would cost more than some stages. The
    key is the checkpoints' sha256s (a replaced file loads anew) and the body config; the last 2 kept."""
    key = sha256_json({"digests": digests, "body": config.body.digest(), "refiner": config.anchors.refiner})
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is None:
            hit = load_pipeline_models(config)
            if hit.digests != {k: v for k, v in digests.items() if k in hit.digests}:
                raise CheckpointError(Path(config.anchors.checkpoint_dir),
                                      "checkpoints changed while they were being loaded", "run the flow again")
            while len(_CACHE) >= 2:
                _CACHE.pop(next(iter(_CACHE)))
            _CACHE[key] = hit
        return hit
