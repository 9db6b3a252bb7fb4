"""Tasks: build the training corpus and train each network (checkpoint + provenance sidecar).

Cache keys: the corpus config digest (building), the corpus manifest digest with the training
config digest and the output folder (training), so a rebuilt corpus or a changed setting retrains
exactly the models it affects. Results are the checkpoint paths with their sha256s, not the models.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import task

from scenemotion.config import AnchorTrainConfig, CompletionTrainConfig, CorpusConfig
from scenemotion.digest import sha256_file
from scenemotion.io.corpus import read_manifest
from scenemotion.planning.train import MapperTrainConfig
from tasks.common import digest_key


def _key(name: str, *parts: Any) -> str:
    return digest_key(f"train-{name}", *[str(p) for p in parts])


def _checkpoint(path: Path, **extra: Any) -> dict[str, Any]:
    return {"path": str(path), "sha256": sha256_file(path), **extra}


@task(name="build-corpus", persist_result=True, retries=1,
      cache_key_fn=lambda _c, p: _key("corpus", p["config"].digest(), Path(p["out"]).resolve()))
def build_corpus(config: CorpusConfig, out: str, cache: str | None = None) -> dict[str, Any]:
    """The procedural (+ CMU mocap) corpus at `out`; reused when `out` already holds one built from `config`."""
    from scenemotion.datasets.corpus.build import build_corpus as build

    manifest = Path(out) / "manifest.json"
    if manifest.exists() and read_manifest(out).get("config_digest") == config.digest():
        return {"corpus": str(out), "digest": read_manifest(out)["digest"], "built": False}
    build(config, out, cache_root=cache)
    return {"corpus": str(out), "digest": read_manifest(out)["digest"], "built": True}


@task(name="train-anchors", persist_result=True,
      cache_key_fn=lambda _c, p: _key("anchors", p["corpus"]["digest"], p["config"].digest(), Path(p["out"]).resolve()))
def train_anchors(corpus: dict[str, Any], out: str, config: AnchorTrainConfig, cache: str | None = None) -> dict:
    """Stage-1 pose CVAE and Place Refiner (`scenemotion.anchors.train`)."""
    from scenemotion.anchors.train import train_from_corpus

    paths = train_from_corpus(corpus["corpus"], out, config, cache_root=cache)
    return {name: _checkpoint(p) for name, p in paths.items()}


@task(name="train-mapper", persist_result=True,
      cache_key_fn=lambda _c, p: _key("mapper", p["corpus"]["digest"], p["config"].digest(), Path(p["out"]).resolve()))
def train_mapper(corpus: dict[str, Any], out: str, config: MapperTrainConfig, cache: str | None = None) -> dict:
    """Stage-2 Neural Mapper (`scenemotion.planning.train`)."""
    from scenemotion.planning.train import train

    path, metrics = train(corpus["corpus"], out, config, cache_root=cache)
    return {"neural_mapper": _checkpoint(path, test_direction_nll=metrics.get("test_direction_nll"))}


@task(name="train-completion", persist_result=True,
      cache_key_fn=lambda _c, p: _key("completion", p["corpus"]["digest"], p["config"].digest(),
                                      Path(p["out"]).resolve()))
def train_completion(corpus: dict[str, Any], out: str, config: CompletionTrainConfig, cache: str | None = None) -> dict:
    """Stage-3 Path Refiner + Motion Synthesizer (`scenemotion.completion.train`)."""
    from scenemotion.completion.train import train_from_corpus

    path, _sidecar = train_from_corpus(corpus["corpus"], out, config, cache_root=cache)
    return {"completion": _checkpoint(path)}
