"""Every trained model `populate` needs, loaded once and passed to each stage, with their checkpoint digests."""

from __future__ import annotations

from dataclasses import dataclass

from scenemotion.anchors.checkpoints import AnchorModels, load_models
from scenemotion.body import body_from_config
from scenemotion.body.base import BodyModel
from scenemotion.completion.checkpoints import load_completion
from scenemotion.completion.model import MotionCompletion
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig
from scenemotion.planning.mapper import NeuralMapper, load_mapper


@dataclass
class PipelineModels:
    """The body and the networks of stages 1–3; `digests` (model name → sha256 of its checkpoint) enter cache keys."""

    body: BodyModel
    anchors: AnchorModels
    mapper: NeuralMapper | None
    completion: MotionCompletion | None
    digests: dict[str, str]


def load_pipeline_models(config: PopulateConfig = DEFAULT_POPULATE) -> PipelineModels:
    """Load only what `config` uses: the Neural Mapper for `plan_method="neural"`, the completion
    networks unless `completion_method="linear"`. A missing checkpoint raises CheckpointError."""
    body = body_from_config(config.body)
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
    return PipelineModels(body=body, anchors=anchors, mapper=mapper, completion=completion, digests=digests)
