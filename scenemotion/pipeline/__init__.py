"""The main job: preprocess → anchors → planning → completion → optimisation → outputs, for one scene.

`populate` runs it as a library call; `tasks/` and `flows/` run the same stage functions as Prefect tasks.
"""

from scenemotion.pipeline.models import PipelineModels, load_pipeline_models
from scenemotion.pipeline.populate import PopulateResult, SampleResult, populate, sample_seed, sequence_id

__all__ = ["PipelineModels", "PopulateResult", "SampleResult", "load_pipeline_models", "populate", "sample_seed",
           "sequence_id"]
