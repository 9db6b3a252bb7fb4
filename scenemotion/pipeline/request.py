"""What one room's populate work needs, as data: `RoomJob` (a scene, its action sequences, K samples) and
`SequenceJob` (one action sequence of it), frozen so they can cross processes and key caches.

Everything a stage reads travels in the job, decided once when it is built: the scene (path or fsspec
URI) and its sha256, the config with the scene's up axis merged in, the sha256 of every checkpoint, and
where the stores and outputs are. `populate` builds one with an in-memory stage store (`store=None`), the
flows with the shared stage store under the cache root.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

from scenemotion.config import PopulateConfig, UpAxis
from scenemotion.ids import sequence_id, stage_keys
from scenemotion.io.publish import is_remote, mirror_folder
from scenemotion.pipeline.collection import SceneEntry
from scenemotion.pipeline.models import STAGE_CHECKPOINTS


@dataclass(frozen=True)
class RegionRef:
    """A room that is one region of a house mesh: which region, the `.house` file, what it says of it."""

    index: int | None  #: None: a region mesh of its own (only the annotations come from the house file)
    house: str | None
    label: str | None = None
    categories: tuple[str, ...] = ()

    def to_json(self) -> dict[str, object]:
        return {"region": self.index, "label": self.label, "categories": list(self.categories), "house": self.house}


@dataclass(frozen=True)
class RoomJob:
    """Populate `sequences` in `scene` with `samples` people each (seed `seed`)."""

    scene: str  #: mesh path or fsspec URI
    scene_id: str  #: its folder under `out`
    sequences: tuple[tuple[str, ...], ...]
    samples: int
    seed: int
    config: PopulateConfig  #: with the scene's up axis in `config.preprocess.up`
    checkpoints: dict[str, str] = field(default_factory=dict)  #: model name → sha256 of its checkpoint
    scene_sha256: str = ""  #: of the mesh + labels sidecar; "" until `with_digest`
    out: str | None = None  #: output folder of the populate files; None: nothing written
    cache: str | None = None  #: scene-cache root (folder or fsspec URI); None: preprocess without a cache
    store: str | None = None  #: stage-result root shared by every worker; None: results stay in memory
    scratch: str = ".scenemotion/scratch"  #: local folder of this machine for downloaded inputs
    region: RegionRef | None = None  #: the room is (annotated as) a region of a house
    publish: str | None = None  #: output store URI (s3://...) that `out`, then a local mirror, is published to

    @classmethod
    def build(cls, scene: str | Path, scene_id: str, sequences: Sequence[Sequence[str]], samples: int, seed: int,
              config: PopulateConfig, checkpoints: dict[str, str], *, up: UpAxis | None = None,
              **where: str | None) -> "RoomJob":
        """A job whose config carries `up` (when given) as the preprocessing up axis; `where`: out, cache,
        store, scratch, scene_sha256."""
        if up is not None and up != config.preprocess.up:
            config = config.replace(preprocess=config.preprocess.replace(up=up))  # type: ignore[attr-defined]
        return cls(scene=str(scene), scene_id=scene_id, sequences=tuple(tuple(a) for a in sequences),
                   samples=int(samples), seed=int(seed), config=config, checkpoints=dict(checkpoints),
                   **{k: v for k, v in where.items() if v is not None})  # type: ignore[arg-type]

    def with_digest(self, scene_sha256: str) -> "RoomJob":
        return replace(self, scene_sha256=scene_sha256)

    def sequence(self, actions: Sequence[str]) -> "SequenceJob":
        return SequenceJob(self, tuple(actions))

    def jobs(self) -> list["SequenceJob"]:
        """One job per action sequence, in order."""
        return [self.sequence(a) for a in self.sequences]


@dataclass(frozen=True)
class SequenceJob:
    """One action sequence of a `RoomJob`: what a worker needs to run any of its stages."""

    room: RoomJob
    actions: tuple[str, ...]

    scene = property(lambda self: self.room.scene)
    scene_id = property(lambda self: self.room.scene_id)
    scene_sha256 = property(lambda self: self.room.scene_sha256)
    seed = property(lambda self: self.room.seed)
    samples = property(lambda self: self.room.samples)
    config = property(lambda self: self.room.config)
    out = property(lambda self: self.room.out)

    @property
    def sequence_id(self) -> str:
        return sequence_id(self.actions, self.seed)

    @functools.cached_property
    def keys(self) -> dict[str, str]:
        """stage → content key of its result (`scenemotion.ids.stage_keys`)."""
        return stage_keys(self)

    def used_checkpoints(self, stage: str) -> dict[str, str]:
        """model → sha256 of each checkpoint `stage` reads."""
        return {m: self.room.checkpoints[m] for m in STAGE_CHECKPOINTS.get(stage, ()) if m in self.room.checkpoints}


@dataclass(frozen=True)
class CollectionRequest:
    """Many rooms × the same action sequences: what `populate_collection` and the flows built on it fan out.

    `rooms()` makes one `RoomJob` per scene, each with its own up axis, every job sharing the config, the
    checkpoint digests (computed once, by whoever builds the request) and the stores."""

    scenes: tuple[SceneEntry, ...]
    sequences: tuple[tuple[str, ...], ...]
    samples: int
    seed: int
    config: PopulateConfig
    checkpoints: dict[str, str]
    out: str  #: output folder (absolute) or output store URI (s3://bucket/prefix, `io.publish`)
    cache: str  #: scene cache and stage store root
    scratch: str  #: local folder for downloaded inputs

    @property
    def publish(self) -> str | None:
        """The output store URI when `out` is one, else None (the files are written in place)."""
        return self.out if is_remote(self.out) else None

    @property
    def local_out(self) -> Path:
        """Where this machine writes the outputs: `out`, or the local mirror of the output store."""
        return mirror_folder(self.out, self.scratch) if self.publish else Path(self.out)

    def room(self, scene: SceneEntry, scene_sha256: str = "") -> RoomJob:
        room = RoomJob.build(scene.path, scene.scene_id, self.sequences, self.samples, self.seed, self.config,
                             self.checkpoints, up=scene.up, out=str(self.local_out), cache=self.cache,  # type: ignore[arg-type]
                             store=self.cache, scratch=self.scratch, scene_sha256=scene_sha256, publish=self.publish)
        if scene.annotations() is None:
            return room
        return replace(room, region=RegionRef(scene.region, scene.house, scene.label, tuple(scene.categories)))

    def rooms(self) -> list[RoomJob]:
        return [self.room(s) for s in self.scenes]
