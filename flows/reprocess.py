"""`reprocess_after_retraining`: rerun a collection with new checkpoints; only what changed is recomputed.

A stage's cache key holds the sha256 of every checkpoint it reads (`scenemotion.ids.stage_keys`), so
with a new Neural Mapper preprocessing and anchors are cache hits while planning, completion,
optimisation and export run again. `<out>/reprocess.json` lists the changed models and, per room and
sequence, which stages were reused and which were recomputed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Sequence

from prefect import flow
from prefect.states import State

from flows.common import (
    collection_request,
    fan_out,
    final_state,
    local_output,
    populate_config,
    publish_root_files,
    read_summary,
)
from flows.runtime import ApiServer, dask_runner, run_on_dask
from flows.scene_root import configured_root
from scenemotion.io.atomic import write_json_atomic
from scenemotion.io.publish import Publisher

REPROCESS_FORMAT = "scenemotion.reprocess/1"


def recorded_checkpoints(out: Path) -> dict[str, str]:
    """model → sha256 that the outputs in `out` were made with (from its report.json), {} when none."""
    try:
        scenes = json.loads((out / "report.json").read_text()).get("scenes", {})
    except (OSError, json.JSONDecodeError):
        return {}
    for scene in scenes.values():
        for seq in scene.get("sequences", {}).values():
            if seq.get("status") == "ok" and seq.get("digests"):
                return dict(seq["digests"].get("checkpoints", {}))
    return {}


def reuse_report(summary: dict[str, Any], previous: dict[str, str], new: dict[str, str]) -> dict[str, Any]:
    """What changed and, per room and sequence, which stages were reused (cache hits) and recomputed."""
    per_room = {sid: {seq: {"reused": [s for s, r in rec["stages"].items() if r["cached"]],
                            "recomputed": [s for s, r in rec["stages"].items() if not r["cached"]],
                            "status": rec["status"]}
                      for seq, rec in room["sequences"].items()}
                for sid, room in summary["rooms"].items()}
    return {"format": REPROCESS_FORMAT, "flow_run_id": summary["flow_run_id"],
            "changed_models": sorted(m for m in set(previous) | set(new) if previous.get(m) != new.get(m)),
            "previous_checkpoints": previous, "checkpoints": new,
            "reused": {s: n["cached"] for s, n in summary["stages"].items()},
            "recomputed": {s: n["computed"] for s, n in summary["stages"].items()},
            "rooms": per_room, "failed": summary["failed"], "failures": summary["failures"]}


@flow(name="reprocess-after-retraining", task_runner=dask_runner(), log_prints=True)
def reprocess_after_retraining(scenes: list[str], checkpoints: str,
                               actions: list[str] = ["sit,lie,stand"], samples: int = 1,  # noqa: B006
                               seed: int = 0, out: str = "out", cache: str | None = None,
                               config: dict[str, Any] | None = None, up: str = "z",
                               scene_root: str | None = None) -> State:
    """Repopulate `scenes` into `out` with the checkpoints in `checkpoints`, reusing every unaffected stage;
    with a `scene_root` (or `$SCENEMOTION_SCENE_ROOT`) only scenes under it are accepted."""
    request = collection_request(scenes, actions, samples, seed, out, cache, populate_config(config, checkpoints), up,
                                 configured_root(scene_root))
    if request.publish:  # the outputs' merged report, from the store
        Publisher(request.publish).pull("report.json", request.local_out)
    previous = recorded_checkpoints(request.local_out)
    summary = fan_out(request)
    report = reuse_report(summary, previous, request.checkpoints)
    write_json_atomic(request.local_out / "reprocess.json", report)
    publish_root_files(request, ["reprocess.json"])
    print(f"changed models {report['changed_models']}; reused {report['reused']}; recomputed {report['recomputed']}")
    return final_state(summary)


def run_reprocess(scenes: Sequence[str], checkpoints: str, actions: Sequence[str], samples: int = 1, seed: int = 0,
                  out: str = "out", cache: str | None = None, workers: int | None = None,
                  dask_address: str | None = None, config: dict[str, Any] | None = None, up: str = "z",
                  keep_server: bool = False,
                  on_server: Callable[[ApiServer], None] | None = None) -> tuple[State, dict[str, Any]]:
    """`reprocess_after_retraining` on Dask (see `flows.collection.run_collection`); (state, reprocess report)."""
    params = dict(scenes=[str(s) for s in scenes], checkpoints=str(checkpoints), actions=list(actions),
                  samples=samples, seed=seed, out=str(out), cache=cache, config=config, up=up)
    state = run_on_dask(reprocess_after_retraining, params, workers, dask_address, keep_server, on_server)
    return state, read_summary(local_output(str(out)) / "reprocess.json", state)
