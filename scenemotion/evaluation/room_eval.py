"""The units of work of the evaluation: one room (`evaluate_room`, every table on it) and the corpus' train frames
(`evaluate_reference`, the FD reference row). Each returns a JSON-able part; pooled statistics too large for
JSON (the FD running sums) go to an npz file under `stats_dir` whose path the part names, so `aggregate`
adds rooms exactly. Pure functions of their arguments: the same room, settings and seed give the same part
(but for wall times), so a flow can map them over rooms on any worker.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from scenemotion.evaluation.anchors_table import anchor_table_room
from scenemotion.evaluation.motion_table import corpus_gaussian, motion_table_room
from scenemotion.evaluation.paths_table import path_table_room
from scenemotion.evaluation.plausibility_table import gait_reference, plausibility_room
from scenemotion.evaluation.plots import plot_path_overlay
from scenemotion.evaluation.rooms import RoomSpec, load_room
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.evaluation.stats import StageTimer
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.corpus import load_corpus, read_manifest
from scenemotion.io.npz import write_npz
from scenemotion.pipeline.models import PipelineModels, load_pipeline_models
from scenemotion.threads import single_thread

FORMAT = "scenemotion.evaluation.part/3"  #: 2: Table 3 FD by action; held pose features; 3: unsupported frames


def load_eval_models(settings: EvalSettings) -> PipelineModels:
    """Every model the tables use: the anchor networks, the Neural Mapper and the completion networks."""
    return load_pipeline_models(dataclasses.replace(settings.pipeline, plan_method="neural", completion_method="ours"))


def evaluate_room(room: RoomSpec, settings: EvalSettings, models: PipelineModels | None = None, *,
                  stats_dir: str | Path, cache_root: str | Path | None = None) -> dict[str, Any]:
    """Every table of `settings.tables` on one room: a JSON-able part for `aggregate`.

    Writes `<stats_dir>/<room_id>.stats.npz` (FD running sums) and `<stats_dir>/<room_id>.paths.png` (path
    overlay); loads the models when `models` is None. Runs torch on one thread (parallelism is one room per
    worker).
    """
    stats_dir = Path(stats_dir)
    t0 = time.perf_counter()
    rid = room.room_id
    wall: dict[str, float] = {}
    with single_thread():
        models = models if models is not None else load_eval_models(settings)
        loaded = load_room(room, models, settings.pipeline, cache_root)
        wall["load"] = time.perf_counter() - t0
        timer = StageTimer()
        part: dict[str, Any] = {"format": FORMAT, "kind": "room", "room_id": rid, "spec": dataclasses.asdict(room),
                                "settings": settings.to_dict(), "settings_digest": settings.digest(),
                                "scene_sha256": loaded.scene.scene_digest,
                                "checkpoints": dict(models.digests), "plots": {},
                                "has_reference": loaded.reference is not None and len(loaded.reference) > 0,
                                "has_furniture": loaded.furniture is not None}
        if "anchors" in settings.tables:
            t = time.perf_counter()
            part["anchors"] = anchor_table_room(loaded, settings)
            wall["anchors"] = time.perf_counter() - t
        if "paths" in settings.tables:
            t = time.perf_counter()
            paths = path_table_room(loaded, settings)
            overlay = paths.pop("overlay")
            if overlay:
                part["plots"]["paths"] = str(plot_path_overlay(loaded.scene, overlay, stats_dir / f"{rid}.paths.png",
                                                               f"{rid}: {settings.paths_per_pair} paths per method"))
            part["paths"] = paths
            wall["paths"] = time.perf_counter() - t
        if "motion" in settings.tables:
            t = time.perf_counter()
            part["motion"], arrays = motion_table_room(loaded, settings, timer)
            part["stats"] = str(write_npz(stats_dir / f"{rid}.stats.npz", arrays))
            wall["motion"] = time.perf_counter() - t
        if "plausibility" in settings.tables:
            t = time.perf_counter()
            part["plausibility"] = plausibility_room(loaded, settings, cache_root)
            wall["plausibility"] = time.perf_counter() - t
    part["timings"] = timer.stages
    part["wall_s"] = {**wall, "total": time.perf_counter() - t0}
    return part


def evaluate_reference(corpus: str | Path, settings: EvalSettings, *, stats_dir: str | Path,
                       cache_root: str | Path | None = None) -> dict[str, Any]:
    """The corpus' train frames as FD running sums (`<stats_dir>/reference.stats.npz`): the "train vs test
    frames" floor of Table 3's FD. Floor heights from each train room's (cached) preprocessing; mocap clips
    stand on z = 0."""
    t0 = time.perf_counter()
    corpus = Path(corpus)
    train = load_corpus(corpus, "train")
    floors = {}
    for r in read_manifest(corpus)["rooms"]:
        mesh = corpus / "rooms" / f"{r['room_id']}.ply"
        if r["split"] == "train" and mesh.exists():
            floors[r["room_id"]] = float(preprocess_scene(mesh, settings.pipeline.preprocess,
                                                          cache_root=cache_root).floor.floor_z)
    gauss = corpus_gaussian(train, floors, settings.pipeline.completion.fps)
    stats = write_npz(Path(stats_dir) / "reference.stats.npz", gauss.arrays("reference|train"))
    return {"format": FORMAT, "kind": "reference", "corpus": str(corpus), "stats": str(stats),
            "train_frames": gauss.n, "train_rooms": sorted(set(train.room_id.astype(str).tolist())),
            "settings_digest": settings.digest(), "wall_s": {"total": time.perf_counter() - t0}}


def evaluate_gait_reference(corpus: str | Path | None, settings: EvalSettings) -> dict[str, Any]:
    """The plausibility table's gait reference columns (CMU mocap, the corpus' walks) as a part for `aggregate`."""
    t0 = time.perf_counter()
    with single_thread():
        body = load_eval_models(settings).body
        ref = gait_reference(corpus, body)
    return {"format": FORMAT, "kind": "gait_reference", "corpus": str(corpus) if corpus is not None else None,
            **ref, "settings_digest": settings.digest(), "wall_s": {"total": time.perf_counter() - t0}}

