"""Matterport3D house annotations (`house_segmentations/<house>.house`): levels, room-like regions with
their labels and floor-plan polygons, object categories. A house mesh is many rooms; these records say
which part of it each room is, so a collection can populate one region at a time.

Format (Matterport3D `data_organization.md`): one record per line, fields separated by spaces;
  R region_index level_index 0 0 label  px py pz  xlo ylo zlo xhi yhi zhi  height  0 0 0 0
  S surface_index region_index 0 label  px py pz  nx ny nz  xlo ylo zlo xhi yhi zhi  0 0 0 0 0
  V vertex_index surface_index label  px py pz  nx ny nz  0 0 0
  C category_index category_mapping_index category_mapping_name mpcat40_index mpcat40_name  0 0 0 0 0
  O object_index region_index category_index  px py pz  a0x a0y a0z  a1x a1y a1z  r0 r1 r2  0 ...
A region's extent is the prism over the counter-clockwise polygon of its surfaces' vertices, from its floor
up by `height`. Other records (H, L, P, I, E) are read past.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenemotion.errors import ConfigError

#: region label codes of Matterport3D
REGION_LABELS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway/foyer/lobby",
    "f": "familyroom", "g": "garage", "h": "hallway", "i": "library", "j": "laundryroom/mudroom", "k": "kitchen",
    "l": "living room", "m": "meetingroom/conferenceroom", "n": "lounge", "o": "office",
    "p": "porch/terrace/deck/driveway", "r": "rec/game", "s": "stairs", "t": "toilet", "u": "utilityroom/toolroom",
    "v": "tv", "w": "workout/gym/exercise", "x": "outdoor", "y": "balcony", "z": "other room", "B": "bar",
    "C": "classroom", "D": "dining booth", "S": "spa/sauna", "Z": "junk", "-": "no label",
}
#: mpcat40 category → the label vocabulary of our semantics sidecars (datasets.rooms.ROOM_LABELS)
MPCAT40_TO_ROOM_LABEL = {
    "floor": "floor", "wall": "wall", "ceiling": "wall", "door": "wall", "window": "wall", "column": "wall",
    "beam": "wall", "stairs": "floor", "railing": "wall", "bed": "bed", "sofa": "sofa", "chair": "chair",
    "seating": "chair", "stool": "chair", "table": "table", "counter": "table", "cabinet": "storage",
    "chest_of_drawers": "storage", "shelving": "storage", "sink": "other", "toilet": "chair",
    "bathtub": "other", "cushion": "sofa",
}


@dataclass(frozen=True)
class Region:
    """One room-like region of a house: its label, level, floor-plan polygon (counter-clockwise, (N, 2))
    and vertical extent (z from `z_min` to `z_max`)."""

    index: int
    level: int
    code: str
    polygon: np.ndarray
    z_min: float
    z_max: float

    @property
    def label(self) -> str:
        return REGION_LABELS.get(self.code, self.code)


@dataclass(frozen=True)
class House:
    """The regions of a house file and, per region, the mpcat40 categories of its objects."""

    path: Path
    regions: list[Region]
    categories: dict[int, list[str]] = field(default_factory=dict)  #: region index → sorted category names
    category_names: dict[int, str] = field(default_factory=dict)  #: category index → mpcat40 name
    #: category_mapping_index (what a mesh face's category field holds) → mpcat40 name
    mapping_names: dict[int, str] = field(default_factory=dict)

    def region(self, index: int) -> Region:
        for r in self.regions:
            if r.index == index:
                return r
        raise ConfigError(f"house file {self.path}: no region {index} (it has {[r.index for r in self.regions]})")


def _floats(fields: list[str], start: int, n: int) -> list[float]:
    return [float(x) for x in fields[start:start + n]]


def read_house(path: str | Path) -> House:
    """Parse a `.house` file; ConfigError naming the file and line when a record is malformed."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"house file {path}: cannot be read ({exc})") from exc
    regions: dict[int, dict] = {}
    surfaces: dict[int, int] = {}  # surface → region
    polygon: dict[int, list[tuple[float, float, float]]] = {}  # surface → vertices
    category_names: dict[int, str] = {}
    mapping_names: dict[int, str] = {}
    objects: list[tuple[int, int]] = []  # (region, category)
    for number, line in enumerate(lines, 1):
        f = line.split()
        if not f:
            continue
        try:
            if f[0] == "R":
                box = _floats(f, 9, 6)
                regions[int(f[1])] = {"level": int(f[2]), "code": f[5], "box": box, "height": float(f[15])}
            elif f[0] == "S":
                surfaces[int(f[1])] = int(f[2])
            elif f[0] == "V":
                polygon.setdefault(int(f[2]), []).append(tuple(_floats(f, 4, 3)))  # type: ignore[arg-type]
            elif f[0] == "C":
                category_names[int(f[1])] = f[5] if len(f) > 5 else f[3]
                mapping_names[int(f[2])] = category_names[int(f[1])]
            elif f[0] == "O":
                objects.append((int(f[2]), int(f[3])))
        except (IndexError, ValueError) as exc:
            raise ConfigError(f"house file {path}, line {number}: malformed {f[0]} record ({exc}); see the "
                              "Matterport3D house_segmentations format") from exc
    out = []
    for index in sorted(regions):
        rec = regions[index]
        xlo, ylo, zlo, xhi, yhi, zhi = rec["box"]
        verts = [v for s, r in surfaces.items() if r == index for v in polygon.get(s, [])]
        poly = (np.array([v[:2] for v in verts], dtype=np.float64) if len(verts) >= 3
                else np.array([[xlo, ylo], [xhi, ylo], [xhi, yhi], [xlo, yhi]], dtype=np.float64))
        floor = min([v[2] for v in verts], default=zlo)
        out.append(Region(index=index, level=rec["level"], code=rec["code"], polygon=poly, z_min=float(floor),
                          z_max=float(max(zhi, floor + rec["height"]))))
    per_region: dict[int, set[str]] = {}
    for region, category in objects:
        name = category_names.get(category)
        if name and name not in ("void", "misc", "objects", "unlabeled"):
            per_region.setdefault(region, set()).add(name)
    return House(path=path, regions=out, categories={r: sorted(n) for r, n in per_region.items()},
                 category_names=category_names, mapping_names=mapping_names)


def region_faces(centroids: np.ndarray, region: Region, margin_m: float = 0.3) -> np.ndarray:
    """Which faces (by centroid (F, 3)) belong to the region: inside its prism, the floor plan grown by
    `margin_m` so that the walls around it and the doorways' jambs come along."""
    import shapely

    z = centroids[:, 2]
    inside = (z >= region.z_min - margin_m) & (z <= region.z_max + margin_m)
    grown = shapely.Polygon(region.polygon).buffer(margin_m)
    idx = np.flatnonzero(inside)
    inside[idx] = shapely.contains_xy(grown, centroids[idx, 0], centroids[idx, 1])
    return inside
