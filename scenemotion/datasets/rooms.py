"""Procedural furnished rooms: a floor/wall shell plus real furniture, as PLY + labels + layout JSON.

The scenes to develop and test the pipeline on (`scenemotion make-room`). A room is drawn entirely
from `numpy.random.default_rng(seed)`, so the same kind and seed give byte-identical files. World
frame: z up, metres, top of the floor at z = 0. Furniture comes from the Sweet Home 3D catalog in
`scenemotion.datasets.furniture` (front towards local −y), or box primitives when it is missing.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from shapely.geometry import Point, Polygon
from shapely.geometry import box as shapely_box
from shapely.ops import unary_union

from scenemotion.config import DEFAULT_ROOM, RoomConfig
from scenemotion.datasets.furniture import (
    FurnitureLibrary,
    FurnitureModel,
    box_mesh,
    open_library,
    primitive_model,
    warn_primitives,
)
from scenemotion.errors import ConfigError, FurnitureLibraryError
from scenemotion.io.atomic import write_bytes_atomic
from scenemotion.io.layout import FURNITURE_FORMAT, RoomRect

#: fixed label vocabulary of the `.labels.json` sidecar; the index is the label id
ROOM_LABELS: tuple[str, ...] = ("floor", "wall", "bed", "sofa", "chair", "table", "storage", "other")
ROOM_KINDS: tuple[str, ...] = ("living", "bedroom", "office", "dining", "apartment")
LABELS_FORMAT = "scenemotion.labels/1"

#: radius of the disc that must pass between furniture (PreprocessConfig.body_radius_m)
WALK_RADIUS_M = 0.2
#: free gap kept between a piece of furniture and a wall or another piece
GAP_M = 0.02
#: depth of the free corridor kept inside the room in front of every door
DOOR_CORRIDOR_M = 1.0
#: interior (x, y) side ranges of a single room; dining rooms and bedrooms are a little deeper so that
#: a table with four chairs, or a double bed with free floor on both sides, fits beside the door corridor
ROOM_SIZES_M: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "living": ((3.5, 6.0), (3.0, 5.0)), "bedroom": ((3.5, 6.0), (3.2, 5.0)),
    "office": ((3.5, 6.0), (3.0, 5.0)), "dining": ((3.8, 6.0), (3.6, 5.0)),
}

# Catalog ids (BlendSwap-CC-0) by role. Left out on purpose: bedWithTexture (its OBJ reaches 13 % past
# the catalog width, and open3d cannot decimate it below ~3100 faces without losing 19 % of its depth).
BEDS = ("bed1", "bed2", "bed3")
SOFAS = ("sofa2", "couch", "winchesterSofa", "couch2")
CHAIRS = ("chair", "chair2", "sillaBlanca", "thonet", "osakaChair", "oakChair", "plasticChair")
ARMCHAIRS = ("armchair2", "modernArmchair", "winchesterArmchair")
LOW_TABLES = ("tableWithTablecloth", "oakTable")
DINING_TABLES = ("table", "oakTable", "tableWithTablecloth")
DESKS = ("lbDesk", "desk")
SHELVES = ("bookcase", "shelves", "verticalShelves")
WARDROBES = ("wardrobeWithSlidingDoors", "cupboard")

_LABEL_OF: dict[str, str] = {
    **{c: "bed" for c in BEDS},
    **{c: "sofa" for c in SOFAS},
    **{c: "chair" for c in CHAIRS + ARMCHAIRS + ("bench",)},
    **{c: "table" for c in DINING_TABLES + DESKS},
    **{c: "storage" for c in SHELVES + WARDROBES + ("bedsideTable2", "televisionCabinet")},
}


# --------------------------------------------------------------------------------------------------
# Public data types


@dataclass(frozen=True)
class RoomFiles:
    """The three files `make_room` wrote, and whether box primitives replaced real furniture."""

    mesh: Path
    labels: Path
    furniture: Path
    used_primitives: bool


# --------------------------------------------------------------------------------------------------
# Entry point


def make_room(
    kind: str,
    seed: int,
    out_dir: str | Path,
    config: RoomConfig = DEFAULT_ROOM,
    library_dir: str | Path | None = None,
) -> RoomFiles:
    """Build a furnished room of `kind` from `seed`; write `<kind>_<seed>.{ply,labels.json,furniture.json}`.

    Kinds: living, bedroom, office, dining, and apartment (a living room and a bedroom sharing a wall
    with a door). Every room also has an entrance door in an outer wall. Furniture comes from
    `<library_dir>/<config.library>.sh3f`; without it, box primitives are used, with a warning.
    """
    if kind not in ROOM_KINDS:
        raise ConfigError(f"unknown room kind {kind!r}; known kinds: {', '.join(ROOM_KINDS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"room seed {seed!r}: use a non-negative integer")
    rng = np.random.default_rng(int(seed))
    shell = _draw_shell(kind, rng, config)
    with _Furniture(config, library_dir) as furniture:
        placed: list[_Placed] = []
        for index, room in enumerate(shell.rooms):
            placed += _furnish(room, index, shell, furniture, rng, config)
        used_primitives = furniture.used_primitives
    return _write_room(kind, int(seed), Path(out_dir), shell, placed, config, used_primitives)


# --------------------------------------------------------------------------------------------------
# Shell: room rectangles, doors, walls


@dataclass(frozen=True)
class _DoorSpec:
    """A door: centre on the wall's mid-line, passage axis, and the rooms it opens into."""

    center: tuple[float, float]
    axis: str
    rooms: tuple[int, ...]


@dataclass
class _Shell:
    rooms: list[RoomRect]
    doors: list[_DoorSpec]
    walls: list[tuple[tuple[float, float], tuple[float, float], int, list[float]]]  # lo, hi, long axis, gap centres
    outer: tuple[tuple[float, float], tuple[float, float]]  # floor slab extent (x, y)


def _draw_shell(kind: str, rng: np.random.Generator, config: RoomConfig) -> _Shell:
    """Room sizes and doors: one room, or (apartment) a living room and a bedroom sharing a wall."""
    t = config.wall_thickness_m
    if kind == "apartment":
        depth = _draw_len(rng, 3.5, 5.0)
        w_living, w_bed = _draw_len(rng, 3.5, 5.5), _draw_len(rng, 3.5, 5.0)
        rooms = [RoomRect((0.0, 0.0), (w_living, depth), "living"),
                 RoomRect((w_living + t, 0.0), (w_living + t + w_bed, depth), "bedroom")]
    else:
        (w_lo, w_hi), (d_lo, d_hi) = ROOM_SIZES_M[kind]
        rooms = [RoomRect((0.0, 0.0), (_draw_len(rng, w_lo, w_hi), _draw_len(rng, d_lo, d_hi)), kind)]
    x_max, y_max = rooms[-1].max
    walls = [((-t, -t), (x_max + t, 0.0), 0, []), ((-t, y_max), (x_max + t, y_max + t), 0, []),
             ((-t, 0.0), (0.0, y_max), 1, []), ((x_max, 0.0), (x_max + t, y_max), 1, [])]
    doors = [_entrance_door(rooms[0], walls, kind == "apartment", rng, config)]
    if kind == "apartment":
        wall_x = rooms[0].max[0]
        y = _draw_along(rng, 0.0, depth, config.door_width_m)
        walls.append(((wall_x, 0.0), (wall_x + t, depth), 1, [y]))
        doors.append(_DoorSpec((wall_x + t / 2, y), "x", (0, 1)))
    return _Shell(rooms, doors, walls, ((-t, -t), (x_max + t, y_max + t)))


def _draw_len(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A room side in [lo, hi], rounded to 5 cm so that coordinates stay readable."""
    return round(float(rng.uniform(lo, hi)) * 20.0) / 20.0


def _draw_along(rng: np.random.Generator, lo: float, hi: float, width: float) -> float:
    margin = 0.15 + width / 2
    return round(float(rng.uniform(lo + margin, hi - margin)), 3)


def _entrance_door(room: RoomRect, walls: list, apartment: bool, rng: np.random.Generator,
                   config: RoomConfig) -> _DoorSpec:
    """A door in an outer wall of the first room (south, north, west; east too for a single room)."""
    t = config.wall_thickness_m
    sides = 3 if apartment else 4
    side = int(rng.integers(sides))
    (x0, y0), (x1, y1) = room.min, room.max
    if side < 2:  # south or north wall: the door slides along x
        x = _draw_along(rng, x0, x1, config.door_width_m)
        walls[side][3].append(x)
        return _DoorSpec((x, y0 - t / 2 if side == 0 else y1 + t / 2), "y", (0,))
    y = _draw_along(rng, y0, y1, config.door_width_m)
    walls[side][3].append(y)
    return _DoorSpec((x0 - t / 2 if side == 2 else x1 + t / 2, y), "x", (0,))


def _shell_boxes(shell: _Shell, config: RoomConfig) -> list[tuple[tuple[float, ...], tuple[float, ...], str]]:
    """Closed boxes (lo, hi, label): the floor slab, then wall pieces beside and lintels above doors."""
    (ox0, oy0), (ox1, oy1) = shell.outer
    boxes = [((ox0, oy0, -config.floor_thickness_m), (ox1, oy1, 0.0), "floor")]
    half, h, hd = config.door_width_m / 2, config.wall_height_m, config.door_height_m
    for lo, hi, axis, gaps in shell.walls:
        cuts = [lo[axis]] + [c for g in sorted(gaps) for c in (g - half, g + half)] + [hi[axis]]
        for a, b in zip(cuts[0::2], cuts[1::2]):
            boxes.append((_span(lo, hi, axis, a, b, 0.0), _span(lo, hi, axis, a, b, h, upper=True), "wall"))
        for g in sorted(gaps):
            boxes.append((_span(lo, hi, axis, g - half, g + half, hd), _span(lo, hi, axis, g - half, g + half, h, True),
                          "wall"))
    return boxes


def _span(lo: tuple[float, float], hi: tuple[float, float], axis: int, a: float, b: float, z: float,
          upper: bool = False) -> tuple[float, float, float]:
    """A corner of the wall piece from `a` to `b` along the wall's long axis, at height z."""
    corner = list(hi if upper else lo)
    corner[axis] = b if upper else a
    return corner[0], corner[1], z


# --------------------------------------------------------------------------------------------------
# Furniture sources


class _Furniture:
    """Models by catalog id: from the Sweet Home 3D library, or primitives (warned once) without it."""

    def __init__(self, config: RoomConfig, library_dir: str | Path | None) -> None:
        self.max_faces = config.max_faces_per_item
        self.used_primitives = False
        self._cache: dict[str, FurnitureModel] = {}
        self.library: FurnitureLibrary | None
        try:
            self.library = open_library(library_dir, config.library)
        except FurnitureLibraryError as exc:
            self.library = None
            warn_primitives(str(exc))

    def __enter__(self) -> "_Furniture":
        return self

    def __exit__(self, *_: object) -> None:
        if self.library is not None:
            self.library.close()

    def get(self, catalog_id: str) -> FurnitureModel:
        if catalog_id not in self._cache:
            self._cache[catalog_id] = self._load(catalog_id)
        return self._cache[catalog_id]

    def _load(self, catalog_id: str) -> FurnitureModel:
        if self.library is not None:
            try:
                return self.library.model(catalog_id, self.max_faces)
            except FurnitureLibraryError as exc:
                warn_primitives(str(exc))
        self.used_primitives = True
        return primitive_model(catalog_id)


# --------------------------------------------------------------------------------------------------
# Placement


@dataclass
class _Placed:
    """A placed item: pose, footprint, the free floor it needs, its group, and where one reaches it."""

    model: FurnitureModel
    label: str
    center: tuple[float, float]
    yaw: float
    footprint: Polygon
    clearance: list[Polygon]
    access: tuple[float, float] | None
    group: int = -1
    room: int = 0


Pose = tuple[tuple[float, float], float]  # centre (x, y), yaw

# Yaw of an item whose front faces inwards from the side of a rectangle with this outward normal
# (local sides of a table, walls of a room): south → faces +y, north → −y, west → +x, east → −x.
_SIDE_NORMALS = ((0.0, -1.0), (0.0, 1.0), (-1.0, 0.0), (1.0, 0.0))
_SIDE_YAWS = (math.pi, 0.0, math.pi / 2, -math.pi / 2)


def _cos_sin(yaw: float) -> tuple[float, float]:
    """cos and sin, snapped so that right angles give exact zeros and ones."""
    return round(math.cos(yaw), 12) + 0.0, round(math.sin(yaw), 12) + 0.0


def _to_world(pose: Pose, local: np.ndarray) -> np.ndarray:
    """(N, 2) local points → world: rotate by yaw about z, then translate to the centre."""
    (cx, cy), yaw = pose
    c, s = _cos_sin(yaw)
    return np.stack([c * local[:, 0] - s * local[:, 1] + cx, s * local[:, 0] + c * local[:, 1] + cy], axis=1)


def _local_rect(pose: Pose, x0: float, x1: float, y0: float, y1: float) -> Polygon:
    """A rectangle given in the item's local frame, as a world polygon (counter-clockwise)."""
    return Polygon(_to_world(pose, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])))


def _front(yaw: float) -> tuple[float, float]:
    """World direction of the local front (−y): (sin yaw, −cos yaw)."""
    c, s = _cos_sin(yaw)
    return s, -c + 0.0


def _candidate(model: FurnitureModel, label: str, pose: Pose, role: str, clearance_m: float) -> _Placed:
    """Footprint, clearance zones and access point of `model` at `pose` for its `role`.

    Roles: seat (sofa, armchair, chair by a wall: free floor in front); bed (free floor at the foot and
    along both long sides; "bed+x" / "bed-x": the foot and only the side at local +x / −x, for a bed in
    a corner); table (a free ring around); desk (a free strip in front); table_chair (a chair at a table
    or desk: room behind it to pull it out); storage (room in front to open it); bedside (nothing).
    """
    w, d, _ = model.size_m
    fp = _local_rect(pose, -w / 2, w / 2, -d / 2, d / 2)
    c = clearance_m
    zones: list[Polygon] = []
    access: tuple[float, float] | None = None
    if role in ("seat", "bed", "bed+x", "bed-x", "desk"):
        zones.append(_local_rect(pose, -w / 2, w / 2, -d / 2 - c, -d / 2))
        access = None if role == "desk" else _local_point(pose, 0.0, -d / 2 - c / 2)
    if role in ("bed", "bed+x", "bed-x"):
        foot_part = -d / 2 + 0.6 * d  # the head end is left for bedside tables
        if role != "bed-x":
            zones.append(_local_rect(pose, w / 2, w / 2 + c, -d / 2, foot_part))
        if role != "bed+x":
            zones.append(_local_rect(pose, -w / 2 - c, -w / 2, -d / 2, foot_part))
    elif role == "table":
        zones.append(fp.buffer(c, join_style="mitre"))
    elif role == "table_chair":
        zones.append(_local_rect(pose, -w / 2, w / 2, d / 2, d / 2 + 0.4))
        access = _local_point(pose, 0.0, d / 2 + 0.3)
    elif role == "storage":
        zones.append(_local_rect(pose, -w / 2, w / 2, -d / 2 - 0.4, -d / 2))
        access = _local_point(pose, 0.0, -d / 2 - 0.3)
    return _Placed(model, label, pose[0], pose[1], fp, zones, access)


def _local_point(pose: Pose, x: float, y: float) -> tuple[float, float]:
    px, py = _to_world(pose, np.array([[x, y]]))[0]
    return float(px), float(py)


class _Placer:
    """Places items in one room without overlap, keeping clearances, door corridors and a walkway."""

    def __init__(self, room: RoomRect, index: int, doors: list[tuple[tuple[float, float], Polygon]],
                 rng: np.random.Generator) -> None:
        self.room, self.index, self.rng = room, index, rng
        self.area = room.polygon()
        self.walk_area = self.area.buffer(-WALK_RADIUS_M, join_style="mitre")
        self.door_points = [p for p, _ in doors]
        self.corridors = [c for _, c in doors]
        self.placed: list[_Placed] = []
        self._groups = 0

    def place(self, members: list[_Placed], group: int | None = None) -> int | None:
        """Accept `members` together if every rule holds; returns their group id, or None."""
        if group is None:
            group, self._groups = self._groups, self._groups + 1
        accepted: list[_Placed] = []
        for m in members:
            m.group, m.room = group, self.index
            if not self._fits(m, self.placed + accepted):
                return None
            accepted.append(m)
        if not self._walkable(self.placed + accepted):
            return None
        self.placed += accepted
        return group

    def _fits(self, m: _Placed, others: list[_Placed]) -> bool:
        grown = self.area.buffer(1e-6, join_style="mitre")
        if not grown.contains(m.footprint):
            return False
        if any(z.difference(grown).area > 1e-6 for z in m.clearance):
            return False
        if any(_overlaps(m.footprint, c) for c in self.corridors):
            return False
        for o in others:
            if m.footprint.distance(o.footprint) < GAP_M - 1e-9:
                return False
            if o.group != m.group and (any(_overlaps(m.footprint, z) for z in o.clearance)
                                       or any(_overlaps(o.footprint, z) for z in m.clearance)):
                return False
        return True

    def _walkable(self, items: list[_Placed]) -> bool:
        """Doors and every item's access point lie in one connected piece of free floor."""
        blocked = unary_union([i.footprint.buffer(WALK_RADIUS_M, join_style="mitre") for i in items])
        free = self.walk_area.difference(blocked)
        points = self.door_points + [i.access for i in items if i.access is not None]
        pieces = list(getattr(free, "geoms", [free]))
        for piece in pieces:
            if piece.buffer(1e-9).contains(Point(points[0])):
                return all(piece.buffer(1e-9).contains(Point(p)) for p in points)
        return False

    # ---- pose generators

    def wall_poses(self, w: float, d: float, tries: int, sides: tuple[int, ...] = (0, 1, 2, 3)) -> Iterator[Pose]:
        """Poses with the item's back (+y) against a wall, front into the room; `tries` random draws."""
        (x0, y0), (x1, y1) = self.room.min, self.room.max
        for _ in range(tries):
            side = sides[int(self.rng.integers(len(sides)))]
            u = float(self.rng.uniform(0.0, 1.0))
            if side < 2:  # south or north wall: slide along x
                lo, hi = x0 + w / 2 + GAP_M, x1 - w / 2 - GAP_M
                y = y0 + d / 2 + GAP_M if side == 0 else y1 - d / 2 - GAP_M
                if hi >= lo:
                    yield (round(lo + u * (hi - lo), 4), y), _SIDE_YAWS[side]
            else:  # west or east wall: slide along y
                lo, hi = y0 + w / 2 + GAP_M, y1 - w / 2 - GAP_M
                x = x0 + d / 2 + GAP_M if side == 2 else x1 - d / 2 - GAP_M
                if hi >= lo:
                    yield (x, round(lo + u * (hi - lo), 4)), _SIDE_YAWS[side]

    def free_poses(self, tries: int) -> Iterator[Pose]:
        """Anywhere in the room, axis-aligned."""
        (x0, y0), (x1, y1) = self.room.min, self.room.max
        for _ in range(tries):
            x, y = self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)
            yield (round(float(x), 4), round(float(y), 4)), float(self.rng.integers(4)) * math.pi / 2

    def try_poses(self, poses: Iterator[Pose], build: Callable[[Pose], list[_Placed]]) -> list[_Placed] | None:
        """Place the members `build` makes for the first pose that fits; None if none does."""
        for pose in poses:
            members = build(pose)
            if members and self.place(members) is not None:
                return members
        return None


def _overlaps(a: Polygon, b: Polygon) -> bool:
    return a.intersects(b) and a.intersection(b).area > 1e-9


# --------------------------------------------------------------------------------------------------
# Room plans


@dataclass
class _Plan:
    """What one room's plan needs: the placer, models, rng and clearance."""

    placer: _Placer
    furniture: _Furniture
    rng: np.random.Generator
    clearance_m: float

    def pick(self, options: tuple[str, ...], shuffle: bool = True) -> list[str]:
        """All `options`, the rng's choice first (or as given), the others as fallbacks when it does not fit."""
        first = int(self.rng.integers(len(options))) if shuffle else 0
        return [options[first]] + [o for i, o in enumerate(options) if i != first]

    def single(self, catalog_id: str, role: str, pose: Pose) -> list[_Placed]:
        model = self.furniture.get(catalog_id)
        return [_candidate(model, _LABEL_OF[catalog_id], pose, role, self.clearance_m)]

    def against_wall(self, options: tuple[str, ...], role: str, tries: int = 120,
                     sides: tuple[int, ...] = (0, 1, 2, 3), shuffle: bool = True) -> _Placed | None:
        """The first of `options` (rng's choice first unless not `shuffle`) that fits with its back to a wall."""
        for cid in self.pick(options, shuffle):
            w, d, _ = self.furniture.get(cid).size_m
            got = self.placer.try_poses(self.placer.wall_poses(w, d, tries, sides),
                                        lambda pose, cid=cid: self.single(cid, role, pose))
            if got:
                return got[0]
        return None


def _furnish(room: RoomRect, index: int, shell: _Shell, furniture: _Furniture, rng: np.random.Generator,
             config: RoomConfig) -> list[_Placed]:
    """Place the furniture of one room according to its kind's plan."""
    doors = [_door_zone(d, room, config) for d in shell.doors if index in d.rooms]
    plan = _Plan(_Placer(room, index, doors, rng), furniture, rng, config.clearance_m)
    _PLANS[room.kind](plan)
    return plan.placer.placed


def _door_zone(door: _DoorSpec, room: RoomRect, config: RoomConfig) -> tuple[tuple[float, float], Polygon]:
    """The access point 0.5 m inside `room` in front of the door, and the corridor kept free there."""
    (x0, y0), (x1, y1) = room.min, room.max
    cx, cy = door.center
    half = config.door_width_m / 2 + 0.1
    if door.axis == "x":
        inward = 1.0 if abs(cx - x0) < abs(cx - x1) else -1.0
        edge = x0 if inward > 0 else x1
        far = edge + inward * DOOR_CORRIDOR_M
        corridor = shapely_box(min(edge, far), cy - half, max(edge, far), cy + half)
        return (edge + inward * 0.5, cy), corridor
    inward = 1.0 if abs(cy - y0) < abs(cy - y1) else -1.0
    edge = y0 if inward > 0 else y1
    far = edge + inward * DOOR_CORRIDOR_M
    corridor = shapely_box(cx - half, min(edge, far), cx + half, max(edge, far))
    return (cx, edge + inward * 0.5), corridor


def _plan_living(plan: _Plan) -> None:
    """Sofa with its back to a wall, a table in front, 1–2 armchairs facing it, a TV cabinet or bookcase."""
    sofa, table = _sofa_with_table(plan)
    if sofa is None:
        sofa = plan.against_wall(SOFAS, "seat", tries=200)
    if table is None:
        table = _free_single(plan, LOW_TABLES, "table")
    for _ in range(int(plan.rng.integers(1, 3))):
        if not (table is not None and _armchair_facing(plan, table)):
            plan.against_wall(ARMCHAIRS, "seat")
    opposite = _opposite_sides(sofa)
    if plan.against_wall(("televisionCabinet", "bookcase"), "storage", sides=opposite) is None:
        plan.against_wall(("televisionCabinet", "bookcase"), "storage")
    if plan.rng.uniform() < 0.5:
        plan.against_wall(SHELVES, "storage")


def _opposite_sides(item: _Placed | None) -> tuple[int, ...]:
    """The wall facing the item's front (a TV faces the sofa)."""
    if item is None:
        return (0, 1, 2, 3)
    fx, fy = _front(item.yaw)
    return ((1,) if fy > 0.5 else (0,) if fy < -0.5 else (3,) if fx > 0.5 else (2,))


def _sofa_with_table(plan: _Plan) -> tuple[_Placed | None, _Placed | None]:
    """A sofa with its back to a wall and a low table a clearance away from its front, placed together."""
    for sofa_id in plan.pick(SOFAS):
        w, d, _ = plan.furniture.get(sofa_id).size_m
        for table_id in plan.pick(LOW_TABLES):
            td = plan.furniture.get(table_id).size_m[1]

            def build(pose: Pose, sofa_id: str = sofa_id, table_id: str = table_id, reach: float =
                      d / 2 + plan.clearance_m + 0.05 + td / 2) -> list[_Placed]:
                fx, fy = _front(pose[1])
                shift = float(plan.rng.uniform(-0.3, 0.3))
                (cx, cy), yaw = pose
                table_pose = ((round(cx + fx * reach - fy * shift, 4), round(cy + fy * reach + fx * shift, 4)), yaw)
                return plan.single(sofa_id, "seat", pose) + plan.single(table_id, "table", table_pose)

            got = plan.placer.try_poses(plan.placer.wall_poses(w, d, 80), build)
            if got:
                return got[0], got[1]
    return None, None


def _free_single(plan: _Plan, options: tuple[str, ...], role: str) -> _Placed | None:
    for cid in plan.pick(options):
        got = plan.placer.try_poses(plan.placer.free_poses(150), lambda pose, cid=cid: plan.single(cid, role, pose))
        if got:
            return got[0]
    return None


def _armchair_facing(plan: _Plan, table: _Placed) -> bool:
    """An armchair beside the table, a clearance away, facing it."""
    tw, td, _ = table.model.size_m
    for cid in plan.pick(ARMCHAIRS):
        d = plan.furniture.get(cid).size_m[1]

        def poses() -> Iterator[Pose]:
            for _ in range(16):
                side = int(plan.rng.integers(4))
                (nx, ny), half = _SIDE_NORMALS[side], (td if side < 2 else tw) / 2
                reach = half + plan.clearance_m + 0.05 + d / 2
                shift = float(plan.rng.uniform(-0.2, 0.2))
                local = np.array([[nx * reach - ny * shift, ny * reach + nx * shift]])
                cx, cy = _to_world((table.center, table.yaw), local)[0]
                yield (round(float(cx), 4), round(float(cy), 4)), table.yaw + _SIDE_YAWS[side]

        if plan.placer.try_poses(poses(), lambda pose, cid=cid: plan.single(cid, "seat", pose)):
            return True
    return False


def _plan_bedroom(plan: _Plan) -> None:
    """Bed with its headboard to a wall, 1–2 bedside tables, a wardrobe, a chair or a desk with its chair."""
    bed = None
    for role in ("bed", "bed+x", "bed-x"):  # free floor on both sides if it fits, else a bed in a corner
        bed = bed or plan.against_wall(BEDS, role, tries=200)
    if bed is not None:
        _bedside_tables(plan, bed, int(plan.rng.integers(1, 3)))
    plan.against_wall(WARDROBES, "storage", tries=200)
    if plan.rng.uniform() < 0.5 and _desk_with_chair(plan):
        return
    if plan.against_wall(CHAIRS, "seat") is None:
        plan.against_wall(ARMCHAIRS, "seat")


def _bedside_tables(plan: _Plan, bed: _Placed, count: int) -> None:
    """Bedside tables at the head of the bed, left and/or right, backs to the same wall."""
    w, d, _ = bed.model.size_m
    model = plan.furniture.get("bedsideTable2")
    bw, bd, _ = model.size_m
    sides = [-1.0, 1.0] if plan.rng.uniform() < 0.5 else [1.0, -1.0]
    for side in sides:
        local = np.array([[side * (w / 2 + GAP_M + 0.01 + bw / 2), d / 2 - bd / 2]])
        cx, cy = _to_world((bed.center, bed.yaw), local)[0]
        pose = ((round(float(cx), 4), round(float(cy), 4)), bed.yaw)
        if plan.placer.place(plan.single("bedsideTable2", "bedside", pose), group=bed.group) is not None:
            count -= 1
        if count == 0:
            return


def _desk_with_chair(plan: _Plan) -> bool:
    """A desk with its back to a wall and a chair in front of it, facing it."""
    chair_id = plan.pick(CHAIRS)[0]
    chair = plan.furniture.get(chair_id)
    for cid in plan.pick(DESKS):
        desk = plan.furniture.get(cid)
        w, d, _ = desk.size_m

        def build(pose: Pose, cid: str = cid, d: float = d) -> list[_Placed]:
            reach = d / 2 + 0.05 + chair.size_m[1] / 2
            fx, fy = _front(pose[1])
            chair_pose = ((round(pose[0][0] + fx * reach, 4), round(pose[0][1] + fy * reach, 4)), pose[1] + math.pi)
            return plan.single(cid, "desk", pose) + plan.single(chair_id, "table_chair", chair_pose)

        if plan.placer.try_poses(plan.placer.wall_poses(w, d, 150), build):
            return True
    return False


def _plan_office(plan: _Plan) -> None:
    """Desk and chair, 1–2 more chairs by the walls, 1–2 bookcases or shelves, maybe a second desk."""
    _desk_with_chair(plan)
    if plan.rng.uniform() < 0.3:
        _desk_with_chair(plan)
    for _ in range(int(plan.rng.integers(1, 3))):
        plan.against_wall(CHAIRS + ARMCHAIRS[:2], "seat")
    for _ in range(int(plan.rng.integers(1, 3))):
        plan.against_wall(SHELVES, "storage")


def _plan_dining(plan: _Plan) -> None:
    """A table near the middle with 4–6 chairs around it facing it, a cupboard, maybe shelves."""
    wanted = int(plan.rng.integers(4, 7))
    chair_id = plan.pick(CHAIRS)[0]
    # fewer than 4 chairs only when the room is too small for 4 around any table
    options = [(t, n) for n in range(wanted, 1, -1) for t in DINING_TABLES]
    for table_id, n in options:
        if _table_with_chairs(plan, table_id, chair_id, n):
            break
    plan.against_wall(("cupboard",) + SHELVES, "storage", tries=150, shuffle=False)
    if plan.rng.uniform() < 0.5:
        plan.against_wall(SHELVES, "storage")


def _table_with_chairs(plan: _Plan, table_id: str, chair_id: str, n: int) -> bool:
    """Table with its long side along the room's long side and `n` chairs facing it, as one group."""
    table, chair = plan.furniture.get(table_id), plan.furniture.get(chair_id)
    slots = _chair_slots(table.size_m, chair.size_m, n)
    if slots is None:
        return False
    room = plan.placer.room
    (x0, y0), (x1, y1) = room.min, room.max
    base_yaw = 0.0 if (x1 - x0 >= y1 - y0) == (table.size_m[0] >= table.size_m[1]) else math.pi / 2

    def poses() -> Iterator[Pose]:
        """The room's centre, then near it, then anywhere; across the room's long side only at the end."""
        for k in range(60):
            spread = 0.0 if k == 0 else (0.25 if k < 20 else 0.5)
            x = (x0 + x1) / 2 + spread * (x1 - x0) * float(plan.rng.uniform(-1.0, 1.0))
            y = (y0 + y1) / 2 + spread * (y1 - y0) * float(plan.rng.uniform(-1.0, 1.0))
            yield (round(x, 4), round(y, 4)), base_yaw + (math.pi / 2 if k >= 45 else 0.0)

    def build(pose: Pose) -> list[_Placed]:
        members = plan.single(table_id, "table", pose)
        for local, yaw in slots:
            cx, cy = _to_world(pose, np.array([local]))[0]
            members += plan.single(chair_id, "table_chair", ((round(float(cx), 4), round(float(cy), 4)), pose[1] + yaw))
        return members

    return plan.placer.try_poses(poses(), build) is not None


def _chair_slots(table_size: tuple[float, float, float], chair_size: tuple[float, float, float],
                 n: int) -> list[tuple[tuple[float, float], float]] | None:
    """Local chair centres and yaws around a table: long sides first, then the ends; None if n do not fit."""
    tw, td, _ = table_size
    cw, cd, _ = chair_size
    fit_x, fit_y = int(tw // (cw + 0.1)), int(td // (cw + 0.1))  # chairs per side along x / along y
    if n == 4 and fit_x >= 2 and tw > 1.5 * td:
        counts = (2, 2, 0, 0)
    elif n == 4:
        counts = (1, 1, 1, 1)
    elif n < 4:
        counts = tuple(1 if i < n else 0 for i in range(4))  # type: ignore[assignment]
    elif n == 5:
        counts = (2, 2, 1, 0)
    else:
        counts = (3, 3, 0, 0) if fit_x >= 3 else (2, 2, 1, 1)
    if max(counts[:2]) > fit_x or max(counts[2:]) > max(fit_y, 1):
        return None
    slots = []
    for side, k in enumerate(counts):
        (nx, ny), length = _SIDE_NORMALS[side], (tw if side < 2 else td)
        reach = (td if side < 2 else tw) / 2 + 0.05 + cd / 2
        for i in range(k):
            along = ((i + 0.5) / k - 0.5) * length
            local = (nx * reach - ny * along, ny * reach + nx * along)
            slots.append((local, _SIDE_YAWS[side]))
    return slots


_PLANS: dict[str, Callable[[_Plan], None]] = {
    "living": _plan_living, "bedroom": _plan_bedroom, "office": _plan_office, "dining": _plan_dining,
}


# --------------------------------------------------------------------------------------------------
# Output


def _write_room(kind: str, seed: int, out_dir: Path, shell: _Shell, placed: list[_Placed], config: RoomConfig,
                used_primitives: bool) -> RoomFiles:
    """Assemble the mesh and write the PLY, labels and furniture files, each atomically."""
    vertices, faces, labels = _assemble(shell, placed, config)
    name = f"{kind}_{seed}"
    files = RoomFiles(out_dir / f"{name}.ply", out_dir / f"{name}.labels.json", out_dir / f"{name}.furniture.json",
                      used_primitives)
    write_bytes_atomic(files.mesh, ply_bytes(vertices, faces, comment=f"scenemotion room {name}"))
    labels_doc = {"format": LABELS_FORMAT, "element": "face",
                  "names": {str(i): n for i, n in enumerate(ROOM_LABELS)}, "labels": labels.tolist()}
    write_bytes_atomic(files.labels, (json.dumps(labels_doc, separators=(",", ":")) + "\n").encode())
    layout_doc = _layout_doc(kind, seed, shell, placed, config)
    write_bytes_atomic(files.furniture, (json.dumps(layout_doc, indent=2) + "\n").encode())
    return files


def _assemble(shell: _Shell, placed: list[_Placed],
              config: RoomConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One triangle soup: shell boxes then items; (V, 3) float32, (F, 3) int32, (F,) labels."""
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    for lo, hi, label in _shell_boxes(shell, config):
        box = box_mesh(lo, hi)
        parts.append((np.asarray(box.vertices), np.asarray(box.faces), ROOM_LABELS.index(label)))
    for item in placed:
        local = item.model.vertices
        xy = _to_world((item.center, item.yaw), local[:, :2])
        parts.append((np.column_stack([xy, local[:, 2]]), item.model.faces, ROOM_LABELS.index(item.label)))
    offsets = np.cumsum([0] + [len(v) for v, _, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _, _ in parts]).astype(np.float32)
    faces = np.concatenate([f + o for (_, f, _), o in zip(parts, offsets)]).astype(np.int32)
    labels = np.concatenate([np.full(len(f), lab, dtype=np.int64) for _, f, lab in parts])
    return vertices, faces, labels


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, comment: str = "") -> bytes:
    """Binary little-endian PLY of a triangle mesh: float32 x, y, z and uchar/int32 vertex lists."""
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {comment}"] if comment else []
    header += [f"element vertex {len(vertices)}", "property float x", "property float y", "property float z",
               f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header", ""]
    face_rec = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_rec["n"], face_rec["idx"] = 3, faces
    return "\n".join(header).encode("ascii") + np.asarray(vertices, dtype="<f4").tobytes() + face_rec.tobytes()


def _r(x: float) -> float:
    """Round for JSON (1 µm) and turn −0.0 into 0.0, so files read cleanly and compare byte for byte."""
    return round(float(x), 6) + 0.0


def _layout_doc(kind: str, seed: int, shell: _Shell, placed: list[_Placed], config: RoomConfig) -> dict[str, Any]:
    return {
        "format": FURNITURE_FORMAT,
        "kind": kind,
        "seed": seed,
        "floor_z": 0.0,
        "rooms": [{"min": [_r(v) for v in r.min], "max": [_r(v) for v in r.max], "kind": r.kind} for r in shell.rooms],
        "doors": [{"center": [_r(v) for v in d.center], "width_m": _r(config.door_width_m), "axis": d.axis}
                  for d in shell.doors],
        "items": _items_doc(placed),
    }


def _items_doc(placed: list[_Placed]) -> list[dict[str, Any]]:
    counts: dict[str, int] = {}
    items = []
    for p in placed:
        number = counts.get(p.label, 0)
        counts[p.label] = number + 1
        m = p.model
        yaw = math.atan2(math.sin(p.yaw), math.cos(p.yaw))
        items.append({
            "id": f"{p.label}_{number}", "label": p.label, "name": m.name, "catalog_id": m.catalog_id,
            "library": m.library, "source": m.source, "room": p.room,
            "center": [_r(v) for v in p.center], "yaw_rad": _r(yaw), "size_m": [_r(v) for v in m.size_m],
            "footprint": [[_r(x), _r(y)] for x, y in list(p.footprint.exterior.coords)[:4]],
            "front": [_r(v) for v in _front(p.yaw)], "surface_height_m": _surface(p),
            "creator": m.creator, "license": m.license,
        })
    return items


def _surface(p: _Placed) -> float | None:
    """Seat top (chairs, sofas, benches), mattress top (beds), table top (tables); None for storage."""
    if p.label == "storage":
        return None
    if p.model.surface_height_m is not None:
        return _r(p.model.surface_height_m)
    return _r(p.model.size_m[2]) if p.label == "table" else None
