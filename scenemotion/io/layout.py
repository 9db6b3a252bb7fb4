"""The furniture layout of a room, as written by `make_room` to `<room>.furniture.json`, and its reader.

Rooms, doors and placed furniture (centre, yaw, size, footprint, front, seat/bed/table surface
height). The corpus, the anchor stage and the tests read layouts through `load_furniture`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box

from scenemotion.errors import SceneError

FURNITURE_FORMAT = "scenemotion.furniture/1"


@dataclass(frozen=True)
class RoomRect:
    """A room's free floor: the axis-aligned rectangle between the inner faces of its walls."""

    min: tuple[float, float]
    max: tuple[float, float]
    kind: str = ""

    def polygon(self) -> Polygon:
        return shapely_box(self.min[0], self.min[1], self.max[0], self.max[1])


@dataclass(frozen=True)
class Door:
    """A door gap. `axis` is the world axis one walks along to pass through it (the wall's normal)."""

    center: tuple[float, float]
    width_m: float
    axis: str


@dataclass(frozen=True)
class FurnitureItem:
    """One placed piece of furniture, as in `<room>.furniture.json`.

    `front` is the world direction of the item's front side (local −y rotated by `yaw_rad`): the way a
    person sitting on a chair, sofa or bench faces, and the foot end of a bed (headboard → foot). For
    tables, desks and storage it is the side a person uses them from, so that person faces −front.
    """

    id: str  #: label and running number, e.g. "chair_2"
    label: str  #: a ROOM_LABELS name
    name: str  #: the catalog's display name
    catalog_id: str  #: short catalog id, e.g. "oakChair" (primitives: the entry they stand in for)
    library: str  #: "BlendSwap-CC-0", or "primitive"
    source: str  #: "sweethome3d" or "primitive"
    center: tuple[float, float]  #: footprint centre (x, y), metres
    yaw_rad: float  #: rotation about +z from the local frame, in (−π, π]
    size_m: tuple[float, float, float]  #: width (local x), depth (local y), height
    footprint: tuple[tuple[float, float], ...]  #: 4 world corners, counter-clockwise
    front: tuple[float, float]  #: unit (dx, dy), see above
    surface_height_m: float | None  #: seat top, mattress top or table top above the floor; None otherwise
    creator: str
    license: str
    room: int = 0  #: index into FurnitureLayout.rooms

    def footprint_polygon(self) -> Polygon:
        return Polygon(self.footprint)


@dataclass(frozen=True)
class FurnitureLayout:
    """The contents of a `<room>.furniture.json`: room rectangles, doors and furniture."""

    kind: str
    seed: int
    floor_z: float
    rooms: tuple[RoomRect, ...]
    doors: tuple[Door, ...]
    items: tuple[FurnitureItem, ...]


def load_furniture(path: str | Path) -> FurnitureLayout:
    """Read a `<room>.furniture.json` back into dataclasses; raises SceneError if it is malformed."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != FURNITURE_FORMAT:
            raise ValueError(f"format is {doc.get('format')!r}, expected {FURNITURE_FORMAT!r}")
        return FurnitureLayout(
            kind=str(doc["kind"]),
            seed=int(doc["seed"]),
            floor_z=float(doc["floor_z"]),
            rooms=tuple(RoomRect(_pair(r["min"]), _pair(r["max"]), str(r.get("kind", ""))) for r in doc["rooms"]),
            doors=tuple(Door(_pair(d["center"]), float(d["width_m"]), str(d["axis"])) for d in doc["doors"]),
            items=tuple(_item_from_json(i) for i in doc["items"]),
        )
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise SceneError(path, f"is not a readable furniture layout ({type(exc).__name__}: {exc})",
                         "regenerate it with scenemotion make-room") from exc


def _pair(values: Any) -> tuple[float, float]:
    x, y = values
    return float(x), float(y)


def _item_from_json(d: dict[str, Any]) -> FurnitureItem:
    surface = d["surface_height_m"]
    return FurnitureItem(
        id=str(d["id"]), label=str(d["label"]), name=str(d["name"]), catalog_id=str(d["catalog_id"]),
        library=str(d["library"]), source=str(d["source"]), center=_pair(d["center"]),
        yaw_rad=float(d["yaw_rad"]), size_m=tuple(float(v) for v in d["size_m"]),  # type: ignore[arg-type]
        footprint=tuple(_pair(p) for p in d["footprint"]), front=_pair(d["front"]),
        surface_height_m=None if surface is None else float(surface), creator=str(d["creator"]),
        license=str(d["license"]), room=int(d.get("room", 0)),
    )
