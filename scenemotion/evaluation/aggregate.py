"""`aggregate`: the parts of every room (and the corpus reference) → the evaluation's results, one dict.

Pooled exactly: K-means diversity is averaged over (room, action) sets, rates and physical sums are added over
anchors and frames, APD is averaged over anchor pairs, and FD is fitted from the rooms' added running sums.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

import scenemotion.evaluation.anchors_table as anchors_table
import scenemotion.evaluation.motion_table as motion_table
import scenemotion.evaluation.paths_table as paths_table
import scenemotion.evaluation.plausibility_table as plausibility_table
from scenemotion.errors import ConfigError
from scenemotion.evaluation.paper import paper_numbers
from scenemotion.evaluation.room_eval import FORMAT as PART_FORMAT
from scenemotion.evaluation.stats import RunningGaussian, StageTimer

FORMAT = "scenemotion.evaluation/1"


def _arrays(path: str) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def aggregate(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pool `evaluate_room` parts (and at most one `evaluate_reference` part) into the results of results.json.

    All parts must come from the same settings (their digest); room order is kept as given.
    """
    rooms = [p for p in parts if p.get("kind") == "room"]
    refs = [p for p in parts if p.get("kind") == "reference"]
    gait_refs = [p for p in parts if p.get("kind") == "gait_reference"]
    if not rooms:
        raise ConfigError("aggregate: no room parts; evaluate at least one room (evaluate_room)")
    if len(refs) > 1:
        raise ConfigError(f"aggregate: {len(refs)} reference parts; pass at most one (evaluate_reference)")
    stale = sorted({str(p.get("format")) for p in parts if p.get("format") != PART_FORMAT})
    if stale:
        raise ConfigError(f"aggregate: parts of format {', '.join(stale)} (this code writes {PART_FORMAT}); they lack "
                          "measures it pools — evaluate again into a fresh --out, or delete the old rooms/*.part.json")
    digests = {p["settings_digest"] for p in parts}
    if len(digests) > 1:
        raise ConfigError(f"aggregate: parts come from different evaluation settings ({', '.join(sorted(digests))}); "
                          "evaluate every room with one EvalSettings")
    train = RunningGaussian.from_arrays(_arrays(refs[0]["stats"]), "reference|train") if refs else None
    motion = [p for p in rooms if "motion" in p]
    return {
        "format": FORMAT,
        "settings": rooms[0]["settings"],
        "settings_digest": rooms[0]["settings_digest"],
        "rooms": [{"room_id": p["room_id"], "mesh": p["spec"]["mesh"], "split": p["spec"]["split"],
                   "scene_sha256": p["scene_sha256"], "has_reference": p["has_reference"],
                   "has_furniture": p["has_furniture"]} for p in rooms],
        "has_reference": all(p["has_reference"] for p in rooms),
        "checkpoints": rooms[0]["checkpoints"],
        "table1": anchors_table.pool([p["anchors"] for p in rooms if "anchors" in p]),
        "table2": paths_table.pool([p["paths"] for p in rooms if "paths" in p]),
        "table3": motion_table.pool([p["motion"] for p in motion], [_arrays(p["stats"]) for p in motion], train),
        "plausibility": plausibility_table.pool([{**p["plausibility"], "room_id": p["room_id"]} for p in rooms
                                                 if "plausibility" in p]),
        "gait_reference": ({"columns": gait_refs[0]["columns"], "notes": gait_refs[0]["notes"]} if gait_refs else {}),
        "timings": StageTimer.total(p["timings"] for p in rooms),
        "wall_s": {**{p["room_id"]: p["wall_s"] for p in rooms}, **({"reference": refs[0]["wall_s"]} if refs else {})},
        "plots": {"paths": {p["room_id"]: p["plots"]["paths"] for p in rooms if "paths" in p["plots"]}},
        "paper": paper_numbers(),
    }
