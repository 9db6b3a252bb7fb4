"""`train_models`: build the corpus (or read one) and train every network, each with its checkpoint and
provenance sidecar. The three trainings are independent tasks and run side by side; each is cached by
the corpus digest and its training config, so rerunning after one change retrains only that model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow

from scenemotion.config import AnchorTrainConfig, CompletionTrainConfig, CorpusConfig, with_overrides
from scenemotion.planning.train import MapperTrainConfig
from tasks.common import fresh
from tasks.train import build_corpus, train_anchors, train_completion, train_mapper


def _files(out: str, *models: str) -> list[Path]:
    return [Path(out) / f"{m}{ext}" for m in models for ext in (".pt", ".json")]


@flow(name="train-models", log_prints=True)
def train_models(corpus: str = "corpus", out: str = "data/checkpoints", cache: str | None = None,
                 corpus_config: dict[str, Any] | None = None, anchors_config: dict[str, Any] | None = None,
                 mapper_config: dict[str, Any] | None = None,
                 completion_config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Checkpoints of every model: {model: {"path", "sha256"}} (written into `out`)."""
    ref = fresh(build_corpus, Path(corpus) / "manifest.json")(
        with_overrides(CorpusConfig(), corpus_config, "corpus_config"), corpus, cache)
    futures = [fresh(train_anchors, *_files(out, "anchor_pose_cvae", "anchor_place_refiner")).submit(
                   ref, out, with_overrides(AnchorTrainConfig(), anchors_config, "anchors_config"), cache),
               fresh(train_mapper, *_files(out, "neural_mapper")).submit(
                   ref, out, with_overrides(MapperTrainConfig(), mapper_config, "mapper_config"), cache),
               fresh(train_completion, *_files(out, "completion")).submit(
                   ref, out, with_overrides(CompletionTrainConfig(), completion_config, "completion_config"), cache)]
    models: dict[str, Any] = {}
    for f in futures:
        models.update(f.result())
    print("trained: " + ", ".join(f"{m} {v['sha256'][:12]}" for m, v in models.items()))
    return {"corpus": ref, "checkpoints": models}
