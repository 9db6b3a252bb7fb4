"""A collection of scenes from what users point at: mesh files, folders, glob patterns or manifest files.

    room.ply, s3://bucket/room.ply        one scene
    rooms/                                 every mesh under the folder, recursively; layouts understood:
                                             PROX          <root>/scenes/<name>.ply
                                             Matterport    <root>/<house>/house_segmentations/<house>.ply
                                                             (+ <house>.house: one scene per region)
                                                           <root>/<house>/region_segmentations/region<k>.ply
                                             ours          <root>/rooms/<name>.ply (a corpus), or flat
    "rooms/*.ply", "s3://b/rooms/*.ply"    a glob pattern (local or fsspec)
    collection.txt                          one entry per line (relative to the file; # comments)
    collection.json                         {"scenes": [{"path": ..., "id": ..., "up": "z"}, ...]} or a list

Each scene gets a folder-safe id, unique in the collection: the file's stem where that is unique,
else its path under the folder it was found in (`17DRP5sb8fy-region0`). Semantic sidecars
(`.labels.json`) and files that are not meshes are skipped.

A Matterport house mesh with its `.house` records beside it is one scene per region (`<house>-region<k>`,
cropped from the house mesh when the room is populated), each with the region's label and the categories
of its objects; a region whose own mesh is in `region_segmentations/` uses that mesh instead. A house
file without regions leaves the house one scene.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Iterable, Sequence

import fsspec
from fsspec.implementations.local import LocalFileSystem

from scenemotion.errors import ConfigError
from scenemotion.geometry.scene import SUPPORTED_SUFFIXES
from scenemotion.ids import scene_id_of
from scenemotion.io.matterport import House, read_house

MANIFEST_SUFFIXES = (".txt", ".json")
_GLOB_CHARS = set("*?[")
#: Matterport folders whose meshes are not rooms (per-object meshes, raw scans, panoramas)
_SKIP_PARTS = {"object_segmentations", "undistorted_camera_parameters", "matterport_skybox_images", "cache",
               "frames"}


@dataclass(frozen=True)
class SceneEntry:
    """One scene of a collection: its path or URI, its id in outputs, its up axis."""

    path: str
    scene_id: str
    up: str = "z"
    fixed_id: bool = False  #: the id was given (manifest "id") and is kept as is
    region: int | None = None  #: a region of a Matterport house mesh, cropped from `path` before use
    house: str | None = None  #: the `.house` file of that region
    label: str | None = None  #: the region's label ("bedroom", "living room", …) when annotated
    categories: tuple[str, ...] = ()  #: object categories of the region, when annotated

    @property
    def key(self) -> tuple[str, int | None]:
        return (self.path, self.region)

    def annotations(self) -> dict[str, object] | None:
        """What the house annotations say of this scene (for reports), None when nothing."""
        if self.region is None and self.label is None:
            return None
        return {"region": self.region, "label": self.label, "categories": list(self.categories),
                "house": self.house}

    def __post_init__(self) -> None:
        if self.up not in ("z", "y"):
            raise ConfigError(f"scene {self.path}: up axis {self.up!r}; use 'z' or 'y'")


def _is_mesh(name: str) -> bool:
    n = name.lower()
    return n.endswith(SUPPORTED_SUFFIXES) and not n.endswith(".labels.json")


def _under(root: str, path: str) -> str:
    rel = PurePosixPath(path).relative_to(PurePosixPath(root)) if path.startswith(root) else PurePosixPath(path)
    parts = [p for p in rel.with_suffix("").parts if p not in ("scenes", "rooms", "house_segmentations",
                                                                  "region_segmentations")]
    return "-".join(parts) or rel.stem


def house_file_of(mesh: str) -> Path | None:
    """`<house>/house_segmentations/<house>.house` for a local house mesh or one of its region meshes."""
    p = Path(mesh)
    if p.parent.name == "house_segmentations":
        candidate = p.with_suffix(".house")
    elif p.parent.name == "region_segmentations":
        candidate = p.parent.parent / "house_segmentations" / f"{p.parent.parent.name}.house"
    else:
        return None
    return candidate if candidate.is_file() else None


def _region_index(mesh: str) -> int | None:
    stem = PurePosixPath(mesh).stem
    return int(stem[len("region"):]) if stem.startswith("region") and stem[len("region"):].isdigit() else None


def _with_house(entry: SceneEntry) -> list[SceneEntry]:
    """A house mesh → one entry per annotated region; a region mesh → the entry with its annotations."""
    house_path = house_file_of(entry.path) if entry.annotations() is None else None
    if house_path is None:
        return [entry]
    house: House = read_house(house_path)
    k = _region_index(entry.path)
    if Path(entry.path).parent.name == "region_segmentations":
        if k is None or k not in {r.index for r in house.regions}:
            return [entry]
        r = house.region(k)
        return [dataclasses.replace(entry, house=str(house_path), label=r.label,
                                    categories=tuple(house.categories.get(k, ())))]
    if not house.regions:
        return [entry]
    own = Path(entry.path).parent.parent / "region_segmentations"
    return [dataclasses.replace(entry, scene_id=f"{Path(entry.path).stem}-region{r.index}", region=r.index,
                                house=str(house_path), label=r.label,
                                categories=tuple(house.categories.get(r.index, ())))
            for r in house.regions if not (own / f"region{r.index}.ply").is_file()]


def _from_folder(fs: fsspec.AbstractFileSystem, root: str) -> list[tuple[str, str]]:
    found = []
    for path in sorted(fs.find(root)):
        if _is_mesh(path) and not (set(PurePosixPath(path).parts) & _SKIP_PARTS):
            found.append((path, _under(root, path)))
    return found


def _from_manifest(path: Path, up: str) -> list[SceneEntry]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"collection manifest {path}: cannot be read ({exc})") from exc
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"collection manifest {path}: not JSON ({exc}); give a list of paths or "
                              '{"scenes": [{"path": ...}]}') from exc
        items = doc.get("scenes", []) if isinstance(doc, dict) else doc
        rows = [{"path": i} if isinstance(i, str) else dict(i) for i in items]
    else:
        rows = [{"path": line.strip()} for line in text.splitlines() if line.strip() and not line.startswith("#")]
    out = []
    for row in rows:
        if "path" not in row:
            raise ConfigError(f"collection manifest {path}: entry {row} has no 'path'")
        p = row["path"]
        if "://" not in p and not Path(p).is_absolute():
            p = str((path.parent / p).resolve())
        entries = discover_scenes([p], up=row.get("up", up), check_ids=False)
        if row.get("id") and len(entries) == 1:
            entries = [dataclasses.replace(entries[0], scene_id=scene_id_of(row["id"]), fixed_id=True)]
        out.extend(entries)
    return out


def _entries(item: str, up: str) -> list[SceneEntry]:
    fs, path = fsspec.core.url_to_fs(item)
    local = isinstance(fs, LocalFileSystem)
    name = lambda p: p if local else fs.unstrip_protocol(p)  # noqa: E731
    if _GLOB_CHARS & set(item):
        hits = [p for p in sorted(fs.glob(path)) if _is_mesh(p)]
        if not hits:
            raise ConfigError(f"scene pattern {item!r} matches no mesh file ({', '.join(SUPPORTED_SUFFIXES)})")
        root = path.split("*")[0].rsplit("/", 1)[0]
        return [SceneEntry(name(p), _under(root, p), up) for p in hits]
    if not fs.exists(path):
        raise ConfigError(f"scene {item!r} does not exist; give mesh files, folders, glob patterns or a manifest")
    if fs.isdir(path):
        hits = _from_folder(fs, path)
        if not hits:
            raise ConfigError(f"scene folder {item!r} holds no mesh file ({', '.join(SUPPORTED_SUFFIXES)})")
        return [SceneEntry(name(p), sid, up) for p, sid in hits]
    if local and path.lower().endswith(MANIFEST_SUFFIXES):
        return _from_manifest(Path(path), up)
    if not _is_mesh(path):
        raise ConfigError(f"scene {item!r}: not a mesh ({', '.join(SUPPORTED_SUFFIXES)}) nor a manifest (.txt, .json)")
    return [SceneEntry(name(path), PurePosixPath(path).stem, up)]


def _unique_ids(entries: Sequence[SceneEntry]) -> list[SceneEntry]:
    """Stems where they are unique, else the longer ids; a clash left over gets `-2`, `-3`, …"""
    stems = [scene_id_of(e.scene_id if e.region is not None else PurePosixPath(e.path).stem) for e in entries]
    count = {s: stems.count(s) for s in stems}
    taken: set[str] = set()
    out = []
    for e, stem in zip(entries, stems):
        sid = e.scene_id if e.fixed_id else stem if count[stem] == 1 else scene_id_of(e.scene_id)
        base, k = sid, 2
        while sid in taken:
            sid, k = f"{base}-{k}", k + 1
        taken.add(sid)
        out.append(dataclasses.replace(e, scene_id=sid))
    return out


def discover_scenes(items: Iterable[str | Path], up: str = "z", check_ids: bool = True) -> list[SceneEntry]:
    """Every scene of `items` (files, folders, globs, manifests), each once, in the order given."""
    entries: list[SceneEntry] = []
    seen: set[tuple[str, int | None]] = set()
    for item in items:
        for found in _entries(str(item), up):
            for e in _with_house(found) if "://" not in found.path else [found]:
                if e.key not in seen:
                    seen.add(e.key)
                    entries.append(e)
    if not entries:
        raise ConfigError("no scenes given; pass mesh files, folders, glob patterns or a manifest")
    return _unique_ids(entries) if check_ids else entries
