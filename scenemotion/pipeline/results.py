"""What populating a sequence returns in memory: per sample its stage results, final motion, posed body
and quality numbers (`SampleResult`), and for the sequence its samples and report entry (`PopulateResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenemotion.anchors.sample import Anchors
from scenemotion.completion.inference import CompletedMotion
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.optimize.motion import FinalMotion
from scenemotion.planning.plan import PlannedPath


@dataclass(frozen=True)
class SampleFailure:
    """A sample that a stage could not make (its later stages skip it; the others go on)."""

    stage: str
    error: str  #: "ErrorType: message"


@dataclass(frozen=True)
class SampleResult:
    """One populated sample: the stage results, the final motion and its numbers."""

    index: int
    seed: int
    anchors: Anchors
    paths: list[PlannedPath]
    completed: CompletedMotion  #: before optimisation
    final: FinalMotion  #: after optimisation (the completed motion when it is off)
    joints: np.ndarray  #: (T, J, 3)
    vertices: np.ndarray  #: (T, V, 3), low-res body
    metrics: dict[str, Any]
    timings_s: dict[str, float]
    frames: dict[str, np.ndarray] = field(default_factory=dict)  #: per-frame quality (`quality.frame_measures`)
    folder: Path | None = None


@dataclass(frozen=True)
class PopulateResult:
    """Everything one `populate` call made; `report` is this sequence's entry of report.json."""

    scene_id: str
    sequence_id: str
    actions: tuple[str, ...]
    seed: int
    samples: list[SampleResult]  #: the samples that were made (failed ones are in `failures`)
    report: dict[str, Any]
    failures: dict[int, SampleFailure] = field(default_factory=dict)
    out: Path | None = None
    scene: PreprocessedScene | None = field(default=None, repr=False)
