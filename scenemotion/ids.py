"""Names, seeds and content keys of populate work, in one place (library, tasks and flows all use these).

- ids: `scene_id_of` (folder-safe scene name), `sequence_id` (`sit-lie-stand_seed0`);
- seeds: `derive_seed` from named parts, `sample_seed` (sample k of a call), `stage_seed` (one stage of a
  sample), so a sample never depends on how many others were asked for;
- keys: `stage_key` (content key of one stage result) and `stage_keys` (the chained keys of a sequence's
  stages: a stage's key covers its own inputs and the key of the stage before it, so a changed checkpoint
  changes the key of the stage that reads it and of every stage downstream, and nothing upstream).
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from typing import Any, Protocol, Sequence

from scenemotion.config import PopulateConfig, _Config
from scenemotion.digest import sha256_json

#: the stages of a sequence in order; each depends on the one before it
STAGES = ("preprocess", "anchors", "planning", "completion", "optimisation", "export")

#: bump a stage's version when its code gives other results for the same inputs (reprocesses it and all after);
#: preprocess 2: the room's free space (outside of the room solid)
#: completion 2, export 2: frames labelled with the transitions; skinned motion.glb, room.glb, motion.bvh
#: completion 3, optimisation 2: features no training motion varies at their training value, and held
#: export 3: report.json gains unsupported_frames
#: anchors 2, optimisation 3 (issue 19): the anchors' L-BFGS through the compiled kinematics and their coarse scores
#: summed in float64 (other anchors for some seeds); the Adam steps only on the frames that need work, noise-aware
STAGE_VERSIONS = {"preprocess": 2, "anchors": 2, "planning": 1, "completion": 3, "optimisation": 3, "export": 3}


def scene_id_of(scene: str | Path) -> str:
    """Folder-safe id of a scene file: its stem (NFC), keeping letters and digits of any script and `-_.`,
    anything else replaced by `_`; never empty, never hidden (`日本.ply` → `日本`, `my room.ply` → `my_room`)."""
    stem = unicodedata.normalize("NFC", Path(scene).stem)
    return re.sub(r"[^\w.-]+", "_", stem).lstrip(".") or "scene"


def sequence_id(actions: Sequence[str], seed: int) -> str:
    """Folder name of one action sequence and seed, e.g. `sit-lie-stand_seed0`."""
    return f"{'-'.join(actions)}_seed{int(seed)}"


def derive_seed(*parts: object) -> int:
    """A seed in [0, 2³¹) from any JSON-able parts: sample k of seed s, path i of a sample, …"""
    return int(sha256_json(list(parts))[:8], 16) % (2 ** 31)


def sample_seed(seed: int, k: int) -> int:
    """The seed of sample k of a populate call with `seed`."""
    return derive_seed("sample", int(seed), int(k))


def stage_seed(sample_seed_: int, stage: str) -> int:
    """The seed of one stage ("anchors", "planning", "completion") of the sample whose seed is `sample_seed_`."""
    return derive_seed(sample_seed_, stage)


def stage_key(stage: str, version: int, **inputs: Any) -> str:
    """The 24-hex-digit key of a stage result from JSON-able inputs: upstream keys, config digests, seed,
    checkpoint sha256s. Never arrays: equal inputs give equal keys on every machine."""
    return sha256_json({"stage": stage, "version": version, **inputs})[:24]


def config_digest(config: _Config, drop: tuple[str, ...] = ("checkpoint_dir",)) -> str:
    """Digest of a stage config without where its checkpoints live (their contents enter keys as sha256s)."""
    values = {k: v for k, v in config.to_dict().items() if k not in drop}
    return sha256_json({"config": type(config).__name__, "schema": config.SCHEMA_VERSION, **values})[:16]


class KeyedJob(Protocol):
    """What the stage keys of a sequence are made of (`scenemotion.pipeline.request.SequenceJob` has it)."""

    @property
    def config(self) -> PopulateConfig: ...
    @property
    def scene_sha256(self) -> str: ...
    @property
    def scene_id(self) -> str: ...
    @property
    def actions(self) -> tuple[str, ...]: ...
    @property
    def seed(self) -> int: ...
    @property
    def samples(self) -> int: ...
    @property
    def out(self) -> str | None: ...
    def used_checkpoints(self, stage: str) -> dict[str, str]: ...


def stage_keys(job: KeyedJob) -> dict[str, str]:
    """stage → content key of its result for `job` (see the module docstring)."""
    c = job.config
    body = config_digest(c.body)
    own: dict[str, dict[str, Any]] = {
        "preprocess": {"scene_sha256": job.scene_sha256, "config": config_digest(c.preprocess)},
        "anchors": {"actions": list(job.actions), "seed": int(job.seed), "samples": int(job.samples),
                    "config": config_digest(c.anchors), "body": body},
        "planning": {"config": config_digest(c.plan), "method": c.plan_method},
        "completion": {"config": config_digest(c.completion), "method": c.completion_method, "body": body},
        "optimisation": {"config": config_digest(c.optim), "enabled": bool(c.optimize), "body": body},
        "export": {"out": str(job.room.publish or job.out), "scene_id": job.scene_id, "export_vertices": bool(c.export_vertices),
                   "preview": bool(c.preview), "glb": bool(c.glb), "glb_format": c.glb_format, "glb_room": c.glb_room,
                   "glb_full_body": bool(c.glb_full_body), "bvh": bool(c.bvh), "up": c.preprocess.up},
    }
    keys: dict[str, str] = {}
    previous = None
    for stage in STAGES:
        keys[stage] = stage_key(stage, STAGE_VERSIONS[stage], previous=previous,
                                checkpoints=job.used_checkpoints(stage), **own[stage])
        previous = keys[stage]
    return keys
