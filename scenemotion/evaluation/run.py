"""`run_evaluation`: every room in turn, the corpus reference, then `aggregate` and `write_results` — what
`scenemotion evaluate` runs. A flow fans the same units out instead (one `evaluate_room` per room)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

from scenemotion.evaluation.aggregate import aggregate
from scenemotion.evaluation.report import write_part, write_results
from scenemotion.evaluation.room_eval import (
    evaluate_gait_reference,
    evaluate_reference,
    evaluate_room,
    load_eval_models,
)
from scenemotion.evaluation.rooms import RoomSpec
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.pipeline.models import PipelineModels

Progress = Callable[[str], None]


def run_evaluation(rooms: Sequence[RoomSpec], settings: EvalSettings, out_dir: str | Path, *,
                   cache_root: str | Path | None = None, models: PipelineModels | None = None,
                   command: str | None = None, on_progress: Progress | None = None,
                   gait_corpus: str | Path | None = None) -> dict[str, Any]:
    """Evaluate `rooms` one after the other and write `out_dir`/{results.json, RESULTS.md, plots/, rooms/} (rooms/:
    each part as JSON and its statistics, from which `aggregate` can pool them again).

    The corpus reference (train frames, Table 3's FD floor) is added when the rooms come from a corpus; the
    plausibility table's gait reference reads the rooms' corpus, else `gait_corpus`.
    Returns the results (as written to results.json).
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    stats_dir = out_dir / "rooms"
    say = on_progress or (lambda _msg: None)
    models = models if models is not None else load_eval_models(settings)
    parts = []
    for i, room in enumerate(rooms):
        say(f"room {i + 1}/{len(rooms)}: {room.room_id}")
        parts.append(evaluate_room(room, settings, models, stats_dir=stats_dir, cache_root=cache_root))
        write_part(parts[-1], stats_dir / f"{room.room_id}.part.json")
    corpora = sorted({r.corpus for r in rooms if r.corpus})
    gait_corpus = corpora[0] if corpora else gait_corpus
    if corpora and "motion" in settings.tables:
        say(f"corpus reference: train frames of {corpora[0]}")
        parts.append(evaluate_reference(corpora[0], settings, stats_dir=stats_dir, cache_root=cache_root))
        write_part(parts[-1], stats_dir / "reference.part.json")
    if "plausibility" in settings.tables:
        say("gait reference: CMU mocap and the corpus' walks")
        parts.append(evaluate_gait_reference(gait_corpus, settings))
    results = aggregate(parts)
    results["total_wall_s"] = time.perf_counter() - t0
    if command:
        results["command"] = command
    write_results(results, out_dir)
    return results
