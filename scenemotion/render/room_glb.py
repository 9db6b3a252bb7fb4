"""`<out>/<scene_id>/room.glb`: the room once per scene, which every sample's skinned `motion.glb` refers to.

Last step of the pipeline (outputs). The room mesh (z-up world metres) hangs under node `world_z_up`,
the same −90° rotation about x as in `motion.glb`, so the two line up when imported together. Its
`asset.extras.source` records what it was made from (scene sha256, input up axis, format): a rerun of
any sequence of the scene rewrites the file only when that changed (`room_is_current`), atomically, so
concurrent writers of one scene write the same bytes and the last rename wins.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from scenemotion.io.conventions import CONVENTIONS_FORMAT, WORLD
from scenemotion.render.glb import (
    DEFAULT_SCENE_COLOR,
    GENERATOR,
    Z_UP_TO_Y_UP,
    _Builder,
    _rgba,
    _room_mesh,
    read_glb_json,
    write_glb,
)

#: `asset.extras.source.format` of room.glb; bump it when the file's content changes for the same scene
ROOM_FORMAT = "scenemotion.room-glb/1"
#: the file name, in `<out>/<scene_id>/`
ROOM_FILE = "room.glb"
#: what a sample's motion.glb (in `<out>/<scene_id>/<sequence_id>/sample_<k>/`) writes in `asset.extras.room`
ROOM_REFERENCE = f"../../{ROOM_FILE}"


def room_source(scene_sha256: str, scene_name: str, up: str) -> dict[str, str]:
    """What a room.glb is made from: equal for equal scene bytes, input up axis and format."""
    return {"format": ROOM_FORMAT, "scene_sha256": str(scene_sha256), "scene": str(scene_name), "input_up": str(up)}


def room_is_current(path: str | Path, source: Mapping[str, str]) -> bool:
    """Whether `path` is a room.glb made from `source` (reads only its JSON chunk)."""
    doc = read_glb_json(path)
    return bool(doc) and doc.get("asset", {}).get("extras", {}).get("source") == dict(source)


def write_room_glb(path: str | Path, mesh: Any, source: Mapping[str, str],
                   scene_color: Sequence[float] = DEFAULT_SCENE_COLOR) -> Path:
    """Write the room `mesh` (`trimesh.Trimesh`, z-up world metres) as a static .glb, atomically."""
    b = _Builder()
    room, material = _room_mesh(b, mesh, _rgba(scene_color, "scene_color"))
    axes = {k: WORLD[k] for k in ("units", "up_axis", "front_axis", "handedness")}
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": GENERATOR,
                  "extras": {"source": dict(source), "conventions": {"format": CONVENTIONS_FORMAT, **axes},
                             "up": "source world is z-up; node 'world_z_up' rotates it to glTF y-up"}},
        "scene": 0,
        "scenes": [{"name": "room", "nodes": [0]}],
        "nodes": [{"name": "world_z_up", "rotation": list(Z_UP_TO_Y_UP), "children": [1]}, {"name": "room", "mesh": 0}],
        "meshes": [room], "materials": [material],
    }
    return write_glb(path, doc, b)


__all__ = ["ROOM_FORMAT", "ROOM_FILE", "ROOM_REFERENCE", "room_source", "room_is_current", "write_room_glb"]
