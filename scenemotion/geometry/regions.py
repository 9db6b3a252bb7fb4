"""One region of a Matterport-style house mesh as a scene file of its own: the faces inside the region's
prism (floor plan grown by a margin, so walls and door jambs come along), with a semantics sidecar made
from the house's labels. Written once per version of the house into a scratch folder; the same house
gives the same bytes, so the region's sha256 keys its cache entries like any other scene's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from trimesh.remesh import subdivide_to_size

from scenemotion.digest import sha256_file, sha256_json
from scenemotion.errors import ConfigError
from scenemotion.geometry.scene import LABELS_FORMAT, labels_path_for
from scenemotion.io.atomic import atomic_folder
from scenemotion.io.matterport import MPCAT40_TO_ROOM_LABEL, read_house, region_faces

#: how far past its floor plan a region's faces reach (its walls, the jambs of its doorways)
REGION_MARGIN_M = 0.3
#: faces longer than this are split before they are assigned to regions (scans' faces are far smaller)
SPLIT_EDGE_M = 0.25
#: PLY face properties that hold a face's category (Matterport names them either way)
_CATEGORY_FIELDS = ("category_id", "face_category")


def _face_labels(mesh: trimesh.Trimesh, house_mesh: Path,
                 mapping: dict[int, str]) -> tuple[np.ndarray, dict[int, str]] | None:
    """Per-face labels and names: the house mesh's own sidecar, else its PLY category field mapped to our
    vocabulary (mpcat40 → floor / wall / bed / sofa / chair / table / storage / other); None when neither."""
    sidecar = labels_path_for(house_mesh)
    if sidecar.is_file():
        doc = json.loads(sidecar.read_text())
        if doc.get("element", "face") == "face" and len(doc.get("labels", [])) == len(mesh.faces):
            return np.asarray(doc["labels"], np.int64), {int(k): str(v) for k, v in doc.get("names", {}).items()}
    raw = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data", {})
    field = next((f for f in _CATEGORY_FIELDS if f in raw), None)
    if field is None or not mapping:
        return None
    ours = [MPCAT40_TO_ROOM_LABEL.get(mapping.get(int(c), ""), "other") for c in np.asarray(raw[field]).ravel()]
    names = sorted(set(ours))
    index = {n: i for i, n in enumerate(names)}
    return np.array([index[n] for n in ours], np.int64), dict(enumerate(names))


def region_scene(house_mesh: str | Path, house_file: str | Path, region: int, scratch: str | Path) -> Path:
    """The PLY (and labels sidecar) of `region` of a house mesh, cut out once into `scratch/regions/`."""
    house_mesh, house_file = Path(house_mesh), Path(house_file)
    stat = house_mesh.stat()
    key = sha256_json([str(house_mesh.resolve()), stat.st_size, stat.st_mtime_ns, sha256_file(house_file), region,
                       REGION_MARGIN_M])[:16]
    folder = Path(scratch) / "regions" / key
    target = folder / f"{house_mesh.stem}-region{region}.ply"
    if target.is_file():
        return target
    house = read_house(house_file)
    reg = house.region(region)
    mesh = trimesh.load(house_mesh, force="mesh", process=False, skip_materials=True)
    labels = _face_labels(mesh, house_mesh, house.mapping_names)
    # long faces (a wall along two rooms) are split first, so that their pieces go to the room they bound
    vertices, faces, parent = subdivide_to_size(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                                max_edge=SPLIT_EDGE_M, return_index=True)
    keep = region_faces(vertices[faces].mean(axis=1), reg, REGION_MARGIN_M)
    if not keep.any():
        raise ConfigError(f"region {region} ({reg.label}) of {house_mesh}: no face of the mesh lies in its floor "
                          f"plan; do {house_file} and the mesh belong together?")
    used = np.unique(faces[keep])
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    part = trimesh.Trimesh(vertices[used], remap[faces[keep]], process=False)
    with atomic_folder(folder) as staging:  # another process may cut the same region first
        part.export(staging / target.name)
        if labels is not None:
            doc = {"format": LABELS_FORMAT, "element": "face", "names": {str(k): v for k, v in labels[1].items()},
                   "labels": labels[0][parent[keep]].tolist()}
            labels_path_for(staging / target.name).write_text(json.dumps(doc, separators=(",", ":")))
    return target
