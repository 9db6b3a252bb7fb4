"""The main job: preprocess → anchors → planning → completion → optimisation → export, for one room.

`populate` runs it as a library call; the Prefect tasks of `tasks/` run the same stage bodies
(`pipeline.stages`) through the same orchestrator (`pipeline.runner`), against the shared stage store.
"""

from scenemotion.pipeline.models import PipelineModels, load_pipeline_models
from scenemotion.pipeline.populate import populate
from scenemotion.pipeline.results import PopulateResult, SampleResult

__all__ = ["PipelineModels", "PopulateResult", "SampleResult", "load_pipeline_models", "populate"]
