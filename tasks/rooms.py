"""Task: a procedural furnished room (`scenemotion make-room`), cached by kind, seed and room config."""

from __future__ import annotations

from pathlib import Path

from prefect import task

from scenemotion.config import DEFAULT_ROOM, RoomConfig
from tasks.common import digest_key


@task(name="make-room", persist_result=True, retries=1,
      cache_key_fn=lambda _c, p: digest_key("room", p["kind"], p["seed"], p.get("config", DEFAULT_ROOM).digest(),
                                            str(Path(p["out"]).resolve())))
def make_room(kind: str, seed: int, out: str, config: RoomConfig = DEFAULT_ROOM) -> str:
    """The room's mesh path (`<out>/<kind>_<seed>.ply`, with its labels and furniture sidecars)."""
    from scenemotion.datasets.rooms import make_room as build

    return str(build(kind, seed, out, config).mesh)
