"""`populate_collection`: scenes × action sequences × samples, one room per unit of work on Dask.

    from flows.collection import run_collection
    run_collection(["rooms/"], [["sit", "lie", "stand"]], samples=2, workers=2, out="out")

`run_collection` is what `scenemotion collection` calls: it finds (or starts) a Prefect API that the
Dask workers can reach, builds the task runner (a LocalCluster of `workers` processes, or the
scheduler at `dask_address`) and runs the flow. Each room's stages are cached tasks, so a rerun after
a crash resumes: finished rooms are cache hits. A failed room is in the report with its error; the
flow's final state is Failed and says how many rooms failed when any did.
"""

from __future__ import annotations

import os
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
    store_files,
)
from flows.runtime import ApiServer, dask_runner, local_workers, run_on_dask
from flows.scene_root import configured_root
from scenemotion.browse import browser_files, write_browser


@flow(name="populate-collection", task_runner=dask_runner(), log_prints=True)
def populate_collection(scenes: list[str], actions: list[str] = ["sit,lie,stand"], samples: int = 1,  # noqa: B006
                        seed: int = 0, out: str = "out", cache: str | None = None,
                        config: dict[str, Any] | None = None, checkpoints: str | None = None,
                        up: str = "z", scene_root: str | None = None) -> State:
    """Populate every scene of `scenes` (files, folders, globs, manifests) with every action sequence; with a
    `scene_root` (or `$SCENEMOTION_SCENE_ROOT`) only scenes under it are accepted."""
    request = collection_request(scenes, actions, samples, seed, out, cache, populate_config(config, checkpoints), up,
                                 configured_root(scene_root))
    summary = fan_out(request)
    print(f"{summary['scenes'] - summary['failed']} of {summary['scenes']} rooms ok")
    page = write_browser(request.local_out, present=store_files(request))
    publish_root_files(request, [str(p.relative_to(request.local_out)) for p in browser_files(request.local_out)])
    print(f"browser {request.out}/{page.name}")
    return final_state(summary)


def check_collection(scenes: Sequence[str], actions: Sequence[str] | str, samples: int = 1, seed: int = 0,
                     out: str = "out", cache: str | None = None, workers: int | None = None,
                     dask_address: str | None = None, config: dict[str, Any] | None = None,
                     checkpoints: str | None = None, up: str = "z") -> None:
    """Raise (a ScenemotionError, one line) for the arguments of `run_collection` that the flow would refuse:
    scenes, actions, samples, config overrides, checkpoints and the worker count; nothing is started."""
    collection_request([str(s) for s in scenes], _sequences(actions), samples, seed, str(out), cache,
                       populate_config(config, checkpoints), up, configured_root())
    if not (dask_address or os.environ.get("SCENEMOTION_DASK_ADDRESS")):
        local_workers(workers)


def _sequences(actions: Sequence[str] | str) -> list[str]:
    """Action sequences as the flow takes them: "sit,lie,stand" strings."""
    return [a if isinstance(a, str) else ",".join(a) for a in ([actions] if isinstance(actions, str) else actions)]


def run_collection(scenes: Sequence[str], actions: Sequence[str] | str, samples: int = 1, seed: int = 0,
                   out: str = "out", cache: str | None = None, workers: int | None = None,
                   dask_address: str | None = None, config: dict[str, Any] | None = None,
                   checkpoints: str | None = None, up: str = "z", keep_server: bool = False,
                   on_server: Callable[[ApiServer], None] | None = None, security: Any = None,
                   server_host: str = "127.0.0.1") -> tuple[State, dict[str, Any]]:
    """Run `populate_collection` on Dask with a Prefect API the workers reach; (final state, summary).

    `security`: Dask TLS for the scheduler at `dask_address`; `server_host`: where a server this call
    starts listens (beyond loopback it needs `$PREFECT_SERVER_API_AUTH_STRING`)."""
    params = dict(scenes=[str(s) for s in scenes], actions=_sequences(actions), samples=samples, seed=seed,
                  out=str(out), cache=cache, config=config, checkpoints=checkpoints, up=up)
    state = run_on_dask(populate_collection, params, workers, dask_address, keep_server, on_server, security,
                        server_host)
    return state, read_summary(local_output(str(out)) / "collection.json", state)
