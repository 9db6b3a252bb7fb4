"""Tasks of the `evaluate` flow: one room's part of every table, and the corpus reference part, each cached by
the evaluation settings digest, the room's inputs (mesh + labels, furniture, corpus manifest) and every
checkpoint's sha256."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from prefect import task

from scenemotion.digest import sha256_file
from scenemotion.evaluation import EvalSettings, RoomSpec, evaluate_reference, evaluate_room
from scenemotion.evaluation.report import write_part
from scenemotion.evaluation.room_eval import FORMAT as PART_FORMAT
from scenemotion.geometry.scene import scene_digest
from scenemotion.ids import STAGE_VERSIONS
from scenemotion.pipeline.models import checkpoint_digests
from tasks.common import digest_key


def models_used(settings: EvalSettings) -> dict[str, str]:
    """model → sha256 of every checkpoint the evaluation reads (all methods of every table)."""
    return checkpoint_digests(dataclasses.replace(settings.pipeline, plan_method="neural", completion_method="ours"))


def _room_inputs(room: RoomSpec) -> list[str | None]:
    """Digests of everything a room's part reads: mesh + labels sidecar, furniture layout, its corpus."""
    furniture = sha256_file(room.furniture) if room.furniture and Path(room.furniture).is_file() else None
    corpus = Path(room.corpus) / "manifest.json" if room.corpus else None
    return [scene_digest(room.mesh), furniture, sha256_file(corpus) if corpus and corpus.is_file() else None]


def _part_key(_ctx: Any, p: dict[str, Any]) -> str:
    room: RoomSpec = p["room"]
    # the part's format and the pipeline's stage versions too: code that measures otherwise is another part
    return digest_key("eval", PART_FORMAT, STAGE_VERSIONS, p["settings"].digest(), _room_inputs(room),
                      p["checkpoints"], room.room_id, p["stats_dir"])


def part_files(stats_dir: str, name: str, settings: EvalSettings) -> list[Path]:
    """The files a cached part refers to (its statistics exist only when Table 3 is measured)."""
    return [Path(stats_dir) / f"{name}.part.json"] + \
        ([Path(stats_dir) / f"{name}.stats.npz"] if "motion" in settings.tables else [])


@task(name="evaluate-room", task_run_name="evaluate-{room.room_id}", persist_result=True, cache_key_fn=_part_key)
def room_part(room: RoomSpec, settings: EvalSettings, stats_dir: str, cache: str,
              checkpoints: dict[str, str]) -> dict[str, Any]:
    """One room's part of every table (and its statistics file in `stats_dir`)."""
    part = evaluate_room(room, settings, stats_dir=stats_dir, cache_root=cache)
    write_part(part, Path(stats_dir) / f"{room.room_id}.part.json")
    return part


@task(name="evaluate-reference", persist_result=True,
      cache_key_fn=lambda _c, p: digest_key("eval-ref", p["settings"].digest(), p["corpus_digest"], p["stats_dir"]))
def reference_part(corpus: str, corpus_digest: str, settings: EvalSettings, stats_dir: str, cache: str) -> dict:
    """The corpus' train frames against its test frames: the FD floor of Table 3."""
    part = evaluate_reference(corpus, settings, stats_dir=stats_dir, cache_root=cache)
    write_part(part, Path(stats_dir) / "reference.part.json")
    return part
