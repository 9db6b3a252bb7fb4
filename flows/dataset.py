"""`generate_dataset`: the scheduled job — make rooms (or take a collection), populate them, and write a
versioned parquet dataset with a manifest (`scenemotion.pipeline.dataset`).

Deployed with a cron schedule (deploy/prefect.yaml). The version is a digest of the inputs, so a
scheduled run whose inputs did not change finds every stage cached and rewrites the same version.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow
from prefect.states import State

from flows.collection import final_state, parse_sequences, populate_config, populate_rooms
from flows.runtime import dask_runner
from scenemotion.geometry.scene import scene_digest
from scenemotion.pipeline.artifacts import local_copy
from scenemotion.pipeline.collection import discover_scenes
from scenemotion.pipeline.dataset import dataset_version, write_manifest
from scenemotion.pipeline.models import checkpoint_digests
from tasks import state_dir
from tasks.common import fresh
from tasks.rooms import make_room

ROOM_KINDS = ["bedroom", "living", "office", "dining"]


@flow(name="generate-dataset", task_runner=dask_runner(), log_prints=True)
def generate_dataset(root: str = "datasets", name: str = "scenemotion", scenes: list[str] | None = None,
                     rooms: int = 4, room_kinds: list[str] = ROOM_KINDS, room_seed: int = 0,  # noqa: B006
                     actions: list[str] = ["sit,lie,stand"], samples: int = 2, seed: int = 0,  # noqa: B006
                     cache: str | None = None, config: dict[str, Any] | None = None,
                     checkpoints: str | None = None, up: str = "z") -> State:
    """Populate `scenes` (or `rooms` new procedural rooms) into `<root>/<name>/<version>/` with a manifest."""
    base = Path(root).resolve() / name
    if scenes is None:
        kinds = [room_kinds[i % len(room_kinds)] for i in range(rooms)]
        futures = [fresh(make_room, base / "rooms" / f"{k}_{room_seed + i}.ply").submit(k, room_seed + i,
                                                                                     str(base / "rooms"))
                   for i, k in enumerate(kinds)]
        scenes = [f.result() for f in futures]
    cfg = populate_config(config, checkpoints)
    entries = discover_scenes(scenes, up=up)
    scratch = state_dir() / "scratch"
    inputs = {"scenes": [{"id": e.scene_id, "path": e.path, "up": e.up,
                          "sha256": scene_digest(local_copy(e.path, scratch))} for e in entries],
              "actions": [list(a) for a in parse_sequences(actions)], "samples": samples, "seed": seed,
              "config": cfg.to_dict(), "config_digest": cfg.digest(), "checkpoints": checkpoint_digests(cfg)}
    version = dataset_version({k: v for k, v in inputs.items() if k != "config"})
    out = base / version
    summary = populate_rooms(entries, actions, samples, seed, str(out), cache, cfg, up)
    manifest = write_manifest(out, name, version, inputs)
    print(f"dataset {name} {version}: {manifest['counts']} → {out}")
    return final_state(summary)
