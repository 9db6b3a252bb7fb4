"""Scene loading: a mesh file (PLY/OBJ/GLB/OFF) becomes one validated z-up triangle mesh.

First step of the pipeline. Everything downstream relies on what this module guarantees: finite
vertices, metres, z up, at least one triangle, and per-face semantic labels when a sidecar exists.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from scenemotion.config import UpAxis
from scenemotion.digest import sha256_files
from scenemotion.errors import (
    EmptySceneError,
    NonFiniteSceneError,
    SceneNotFoundError,
    SceneScaleError,
    SemanticsError,
    UnreadableSceneError,
)

SUPPORTED_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
LABELS_FORMAT = "scenemotion.labels/1"
#: a room smaller than this (largest extent) or larger is most likely in the wrong units
MIN_EXTENT_M = 1.0
MAX_EXTENT_M = 200.0


@dataclass(frozen=True)
class Semantics:
    """Per-face integer labels with their names (`names[label]`)."""

    face_labels: np.ndarray  # (F,) int32
    names: dict[int, str] = field(default_factory=dict)

    def name_of(self, label: int) -> str:
        return self.names.get(int(label), f"label_{int(label)}")


@dataclass(frozen=True)
class Scene:
    """A loaded scene: z-up metres, float64 vertices (V, 3), int64 faces (F, 3)."""

    path: Path
    vertices: np.ndarray
    faces: np.ndarray
    digest: str  #: sha256 over the mesh file bytes and the semantics sidecar bytes, if any
    semantics: Semantics | None = None

    @property
    def scene_id(self) -> str:
        return self.path.stem

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3): min and max corner."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    def to_trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def labels_path_for(mesh_path: str | Path) -> Path:
    """The semantics sidecar of a mesh: `room.ply` → `room.labels.json`."""
    p = Path(mesh_path)
    return p.with_name(p.stem + ".labels.json")


def y_up_to_z_up(vertices: np.ndarray) -> np.ndarray:
    """Rotate +90° about x, so that the input's +y becomes +z: (x, y, z) → (x, −z, y)."""
    v = np.asarray(vertices)
    return np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)


def load_scene(path: str | Path, up: UpAxis = "z") -> Scene:
    """Read and validate a scene mesh, rotating y-up input to z-up, with its optional sidecar."""
    path = Path(path)
    _check_is_mesh_file(path)
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise UnreadableSceneError(
            path, f"unsupported format {path.suffix!r}", f"convert it to one of {', '.join(SUPPORTED_SUFFIXES)}"
        )
    vertices, faces = _read_mesh(path)
    if up == "y":
        vertices = y_up_to_z_up(vertices)
    _validate_geometry(path, vertices, faces, up)
    sidecar = labels_path_for(path)
    semantics = _read_semantics(sidecar, len(vertices), faces) if sidecar.is_file() else None
    return Scene(path=path, vertices=vertices, faces=faces, digest=scene_digest(path), semantics=semantics)


def _check_is_mesh_file(path: Path) -> None:
    """Raise a SceneError naming `path` unless it is a non-empty regular file."""
    if path.is_dir():
        raise SceneNotFoundError(path, "is a directory, not a mesh file",
                                 "give one mesh file (PLY/OBJ/GLB/OFF), or use `scenemotion collection` for a folder")
    if not path.is_file():
        raise SceneNotFoundError(path, "no such file", "check the path")
    if path.stat().st_size == 0:
        raise EmptySceneError(path, "the file is empty (0 bytes)", "export the scene again (was the copy interrupted?)")


def scene_digest(path: str | Path) -> str:
    """sha256 over the mesh file's bytes and, when present, its semantics sidecar's bytes."""
    path = Path(path)
    _check_is_mesh_file(path)
    sidecar = labels_path_for(path)
    return sha256_files([path, sidecar] if sidecar.is_file() else [path])


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """All triangles of the file as one mesh, transforms applied, materials skipped, face order kept."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # trimesh raises many kinds; all mean "not a mesh we can read"
        raise UnreadableSceneError(path, f"could not be parsed as a mesh ({type(exc).__name__}: {exc})",
                                   "check that the file is a valid, complete PLY/OBJ/GLB/OFF") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        # force="mesh" yields an empty Scene/List when the file holds no geometry
        raise EmptySceneError(path, "the file contains no triangles", "export the scene as a triangle mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    return vertices, faces


def _validate_geometry(path: Path, vertices: np.ndarray, faces: np.ndarray, up: str) -> None:
    if len(faces) == 0 or len(vertices) == 0:
        raise EmptySceneError(path, "the mesh has no triangles", "export the scene as a triangle mesh")
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise NonFiniteSceneError(path, f"{bad} vertices are NaN or infinite", "repair or re-export the mesh")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise UnreadableSceneError(path, "faces index vertices that do not exist", "repair or re-export the mesh")
    used = vertices[np.unique(faces)]
    extent = used.max(0) - used.min(0)
    largest = float(extent.max())
    if (extent < 1e-6).sum() >= 2:
        raise SceneScaleError(path, "every triangle collapses onto one point or line (degenerate mesh)",
                              "repair or re-export the mesh")
    if largest < MIN_EXTENT_M:
        raise SceneScaleError(path, f"the scene is only {largest:.3g} m across",
                              "it is probably not in metres (millimetres? centimetres?): rescale it to metres")
    if largest > MAX_EXTENT_M:
        raise SceneScaleError(path, f"the scene is {largest:.4g} m across",
                              "it is probably in centimetres or millimetres: rescale it to metres")
    if extent[2] < 1e-6:
        hint = "pass --up y" if up == "z" else "check the up axis"
        raise SceneScaleError(path, "the scene is flat along z (no height)", f"is it y-up? {hint}")


def _read_semantics(sidecar: Path, n_vertices: int, faces: np.ndarray) -> Semantics:
    """Parse `<scene>.labels.json`: per-face or per-vertex labels (vertex labels → majority per face)."""
    try:
        doc = json.loads(sidecar.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SemanticsError(sidecar, f"is not valid JSON ({exc})", "fix or delete the sidecar") from exc
    if not isinstance(doc, dict) or doc.get("format") != LABELS_FORMAT:
        raise SemanticsError(sidecar, f"'format' must be {LABELS_FORMAT!r}", "see README, 'Semantics sidecar'")
    element = doc.get("element", "face")
    try:
        names = {int(k): str(v) for k, v in dict(doc.get("names", {})).items()}
        labels = np.asarray(doc["labels"], dtype=np.int64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SemanticsError(sidecar, f"needs integer 'labels' and a 'names' map ({exc})",
                             "see README, 'Semantics sidecar'") from exc
    expected = {"face": len(faces), "vertex": n_vertices}.get(element)
    if expected is None:
        raise SemanticsError(sidecar, f"'element' is {element!r}", "use 'face' or 'vertex'")
    if labels.shape != (expected,):
        raise SemanticsError(sidecar, f"has {labels.size} {element} labels but the mesh has {expected} {element}s",
                             "regenerate the sidecar for this mesh")
    if element == "vertex":
        labels = _vertex_to_face_labels(labels, faces)
    return Semantics(face_labels=labels.astype(np.int32), names=names)


def _vertex_to_face_labels(vertex_labels: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Majority label of each face's three vertices (first vertex's label on a three-way tie)."""
    a, b, c = (vertex_labels[faces[:, k]] for k in range(3))
    return np.where(b == c, b, a)
