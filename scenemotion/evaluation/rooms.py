"""Which rooms the evaluation runs on: the corpus' test split (rooms unseen in training, with their human
reference motion) or a folder of scene meshes (no reference), and what one room loads once for all tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from scenemotion.anchors.placement import SceneContext
from scenemotion.completion.context import SceneSurface
from scenemotion.config import PopulateConfig
from scenemotion.errors import InputFileError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.ids import scene_id_of
from scenemotion.io.corpus import MANIFEST, Corpus, load_corpus, read_manifest
from scenemotion.io.layout import FurnitureLayout, load_furniture
from scenemotion.optimize import GridSampleSDF
from scenemotion.pipeline.models import PipelineModels
from scenemotion.planning.plan import Planner

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")


@dataclass(frozen=True)
class RoomSpec:
    """One room to evaluate; plain strings, so it travels to workers as is."""

    room_id: str
    mesh: str  #: scene mesh file
    furniture: str | None = None  #: `<room>.furniture.json` (anchor semantic correctness), when there is one
    corpus: str | None = None  #: corpus folder whose test split holds this room's human motion (reference rows)
    split: str = "test"


def corpus_rooms(corpus: str | Path, split: str = "test") -> list[RoomSpec]:
    """The corpus' rooms of `split` (default: the test split, never seen in training), in manifest order."""
    corpus = Path(corpus)
    if not (corpus / MANIFEST).is_file():
        raise InputFileError(corpus, f"no corpus here ({MANIFEST} missing)",
                             "run `make corpus` to build it, pass --corpus DIR, or evaluate a folder of scene "
                             "meshes with --rooms DIR")
    out = []
    for r in read_manifest(corpus)["rooms"]:
        mesh = corpus / "rooms" / f"{r['room_id']}.ply"
        if r["split"] != split or not mesh.exists():  # mocap "rooms" have no mesh
            continue
        out.append(RoomSpec(r["room_id"], str(mesh), _furniture_beside(mesh), str(corpus), split))
    if not out:
        raise InputFileError(corpus, f"the corpus has no {split} rooms with a mesh",
                             "rebuild it with `make corpus` (test rooms are held out by room)")
    return out


def folder_rooms(folder: str | Path) -> list[RoomSpec]:
    """Every scene mesh in `folder` (sorted by name), with its furniture JSON when one lies beside it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(folder, "is not a folder of scene meshes", "pass --rooms test or a folder of "
                             f"{'/'.join(s[1:] for s in MESH_SUFFIXES)} files")
    meshes = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not meshes:
        raise InputFileError(folder, "holds no scene meshes", f"put {', '.join(MESH_SUFFIXES)} files there")
    return [RoomSpec(scene_id_of(mesh), str(mesh), _furniture_beside(mesh), None, "folder") for mesh in meshes]


def _furniture_beside(mesh: Path) -> str | None:
    furniture = mesh.with_name(f"{mesh.stem}.furniture.json")
    return str(furniture) if furniture.is_file() else None


#: the first `make-room` seed of the unseen rooms: the training corpus takes seeds 1000 · corpus seed + i, i < rooms
UNSEEN_FIRST_SEED = 100
UNSEEN_ROOMS = 10


def unseen_rooms(folder: str | Path, n: int = UNSEEN_ROOMS, first_seed: int = UNSEEN_FIRST_SEED,
                 scans: bool = True) -> list[RoomSpec]:
    """`n` rooms no training corpus used (`make-room` seeds `first_seed`…, the kinds in turn) and, with `scans`,
    each one's scan-like shell (`make-room --scan`): built into `folder` where missing, then listed."""
    from scenemotion.datasets.rooms import ROOM_KINDS, make_room
    from scenemotion.datasets.scan import scan_room

    if n < 1:
        raise InputFileError(folder, f"unseen rooms: asked for {n}", "pass --rooms unseen or unseen:N with N >= 1")
    folder = Path(folder)
    out = []
    for i in range(n):
        kind, seed = ROOM_KINDS[i % len(ROOM_KINDS)], first_seed + i
        mesh = folder / f"{kind}_{seed}.ply"
        if not mesh.is_file():
            make_room(kind, seed, folder)
        out.append(RoomSpec(mesh.stem, str(mesh), _furniture_beside(mesh), None, "unseen"))
        if scans:
            scan = folder / f"{kind}_{seed}_scan.ply"
            if not scan.is_file():
                scan_room(mesh, folder, seed)
            out.append(RoomSpec(scan.stem, str(scan), _furniture_beside(scan), None, "unseen"))
    return out


def resolve_rooms(rooms: str, corpus: str | Path = "corpus", build_dir: str | Path | None = None) -> list[RoomSpec]:
    """`rooms="test"`: the corpus' test split; "unseen" or "unseen:N": N (default 10) `make-room` rooms that no
    training corpus used and their scans, built into `build_dir`; anything else: a folder of scene meshes."""
    if rooms == "test":
        return corpus_rooms(corpus)
    if rooms == "unseen" or rooms.startswith("unseen:"):
        count = rooms.partition(":")[2]
        if count and not count.isdigit():
            raise InputFileError(rooms, "is not unseen:N", "pass --rooms unseen or e.g. --rooms unseen:20")
        if build_dir is None:
            raise InputFileError(rooms, "unseen rooms need a folder to be built into", "pass build_dir")
        return unseen_rooms(build_dir, int(count) if count else UNSEEN_ROOMS)
    return folder_rooms(rooms)


@dataclass
class LoadedRoom:
    """What every table of one room shares, built once: the preprocessed scene and its lookups."""

    spec: RoomSpec
    scene: PreprocessedScene
    models: PipelineModels
    planner: Planner

    @cached_property
    def context(self) -> SceneContext:
        return SceneContext(self.scene, self.spec.room_id)

    @cached_property
    def surface(self) -> SceneSurface:
        return SceneSurface(self.scene)

    @cached_property
    def sdf(self) -> TorchSDF:
        return self.context.torch_sdf

    @cached_property
    def lookup(self) -> GridSampleSDF:
        return self.context.sdf_lookup  # the anchors' lookup: one copy of the grid for both

    @cached_property
    def furniture(self) -> FurnitureLayout | None:
        return load_furniture(self.spec.furniture) if self.spec.furniture else None

    @cached_property
    def reference(self) -> Corpus | None:
        """This room's human motion (corpus frames of the room), or None for rooms without a corpus."""
        if self.spec.corpus is None:
            return None
        c = load_corpus(self.spec.corpus, self.spec.split)
        return c.select(c.room_id == self.spec.room_id)

    @property
    def floor_z(self) -> float:
        return float(self.scene.floor.floor_z)


def load_room(spec: RoomSpec, models: PipelineModels, config: PopulateConfig,
              cache_root: str | Path | None) -> LoadedRoom:
    """Preprocess (cached) `spec`'s mesh with `config.preprocess` and build its planner."""
    scene = preprocess_scene(spec.mesh, config.preprocess, cache_root=cache_root)
    return LoadedRoom(spec, scene, models, Planner(scene, config.plan, mapper=models.mapper))


def corpus_runs(c: Corpus) -> list[np.ndarray]:
    """Row indices of each contiguous run (same room and sequence, consecutive frames) of a loaded corpus."""
    key = np.char.add(np.char.add(c.room_id.astype(str), "/"), c.sequence_id.astype(str))
    breaks = np.flatnonzero((key[1:] != key[:-1]) | (np.diff(c.frame) != 1)) + 1
    return [r for r in np.split(np.arange(len(c.frame)), breaks) if len(r)]
