"""`generate_dataset`: the scheduled job — make rooms (or take a collection), populate them, and write a
versioned parquet dataset with a manifest (`scenemotion.pipeline.dataset`).

Deployed with a cron schedule (deploy/prefect.yaml). The version is a digest of the inputs, so a
scheduled run whose inputs did not change finds every stage cached and rewrites the same version.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from prefect import flow
from prefect.states import State

from flows.common import (
    collection_request,
    fan_out,
    final_state,
    local_output,
    output_root,
    populate_config,
    publish_root_files,
    store_files,
)
from flows.runtime import dask_runner
from flows.scene_root import configured_root
from scenemotion.browse import browser_files, write_browser
from scenemotion.io.publish import Publisher, is_remote
from scenemotion.pipeline.dataset import dataset_version, write_manifest
from scenemotion.pipeline.runner import with_scene_digest
from tasks.common import fresh
from tasks.rooms import make_room

ROOM_KINDS = ["bedroom", "living", "office", "dining"]


def publish_rooms(store: Publisher, base: Path, kinds: list[str], first_seed: int) -> list[str]:
    """Procedural rooms made in this process under `base/rooms/` and published to `store` (mesh and sidecars,
    each only when the store lacks it); their URIs in the store."""
    from scenemotion.datasets.rooms import make_room as build

    uris = []
    for i, kind in enumerate(kinds):
        rel = f"rooms/{kind}_{first_seed + i}.ply"
        if not store.exists(rel):
            mesh = Path(build(kind, first_seed + i, base / "rooms").mesh)
            store.put_files(base, [str(p.relative_to(base)) for p in sorted(mesh.parent.glob(mesh.stem + ".*"))
                                   if p.is_file()], last=(rel,))
        uris.append(store.url(rel))
    return uris


@flow(name="generate-dataset", task_runner=dask_runner(), log_prints=True)
def generate_dataset(root: str = "datasets", name: str = "scenemotion", scenes: list[str] | None = None,
                     rooms: int = 4, room_kinds: list[str] = ROOM_KINDS, room_seed: int = 0,  # noqa: B006
                     actions: list[str] = ["sit,lie,stand"], samples: int = 2, seed: int = 0,  # noqa: B006
                     cache: str | None = None, config: dict[str, Any] | None = None,
                     checkpoints: str | None = None, up: str = "z", scene_root: str | None = None) -> State:
    """Populate `scenes` (or `rooms` new procedural rooms) into `<root>/<name>/<version>/` with a manifest;
    given scenes must lie under `scene_root` (or `$SCENEMOTION_SCENE_ROOT`) when one is set."""
    base_uri = f"{output_root(root)}/{name}"
    base = local_output(base_uri)  # the dataset's folder, or this machine's mirror of it in the store
    allowed = configured_root(scene_root) if scenes is not None else None  # rooms it makes itself are its own
    if scenes is None:
        kinds = [room_kinds[i % len(room_kinds)] for i in range(rooms)]
        if is_remote(base_uri):  # made here (cheap), then into the store, where every worker reads them
            scenes = publish_rooms(Publisher(base_uri), base, kinds, room_seed)
        else:
            futures = [fresh(make_room, base / "rooms" / f"{k}_{room_seed + i}.ply").submit(k, room_seed + i,
                                                                                         str(base / "rooms"))
                       for i, k in enumerate(kinds)]
            scenes = [f.result() for f in futures]
    request = collection_request(scenes, actions, samples, seed, base_uri, cache, populate_config(config, checkpoints),
                                 up, allowed)
    room_jobs = [with_scene_digest(r) for r in request.rooms()]  # each scene's sha256 once: version and stage keys
    inputs = {"scenes": [{"id": r.scene_id, "path": r.scene, "up": r.config.preprocess.up, "sha256": r.scene_sha256}
                         for r in room_jobs],
              "actions": [list(a) for a in request.sequences], "samples": samples, "seed": seed,
              "config": request.config.to_dict(), "config_digest": request.config.digest(),
              "checkpoints": request.checkpoints}
    version = dataset_version({k: v for k, v in inputs.items() if k != "config"})
    request = dataclasses.replace(request, out=f"{base_uri}/{version}")
    out = request.local_out
    summary = fan_out(request, [dataclasses.replace(r, out=str(out), publish=request.publish) for r in room_jobs])
    write_browser(out, title=f"{name} {version}", present=store_files(request))  # before the manifest (last)
    publish_root_files(request, [str(p.relative_to(out)) for p in browser_files(out)])
    manifest = write_manifest(out, name, version, inputs, Publisher(request.publish) if request.publish else None)
    print(f"dataset {name} {version}: {manifest['counts']} → {request.out}")
    return final_state(summary)
