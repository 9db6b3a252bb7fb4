"""Build the training corpus: procedural rooms, people moving in them, CMU mocap, one parquet dataset.

`build_corpus(config, out)` makes `config.rooms` rooms with `make_room`, preprocesses each (the
scene cache is shared with the rest of the pipeline), generates `config.minutes_per_room` minutes
of motion per room as episodes, and writes them split by room: the test rooms are never seen in
training. Same config, same corpus, byte for byte.
"""

from __future__ import annotations

import collections
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from scenemotion.body import load_body
from scenemotion.body.pose_code import decode, encode, rotmat_to_6d, sixd_to_rotmat
from scenemotion.config import DEFAULT_PREPROCESS, CorpusConfig
from scenemotion.datasets.corpus.episodes import LABELS, RoomEpisodes
from scenemotion.datasets.corpus.placement import Poser
from scenemotion.datasets.mocap import UNLABELLED, load_cmu_clips
from scenemotion.datasets.rooms import make_room
from scenemotion.digest import sha256_file, sha256_json
from scenemotion.errors import ConfigError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.atomic import write_json_atomic
from scenemotion.io.corpus import FORMAT, MANIFEST, FrameTable, write_room
from scenemotion.io.layout import load_furniture

ProgressCallback = Callable[[str, int, int], None]
#: room kinds that have something to lie on (a bed or a sofa), so a test room covers every action
LIE_KINDS = ("living", "bedroom", "apartment")


@dataclass(frozen=True)
class RoomPlan:
    room_id: str
    kind: str
    seed: int
    split: str


def plan_rooms(config: CorpusConfig) -> list[RoomPlan]:
    """Which rooms the corpus has and which of them are test rooms (chosen among rooms with a bed or sofa)."""
    kinds = config.kinds
    rooms = [(kinds[i % len(kinds)], config.seed * 1000 + i) for i in range(config.rooms)]
    n_test = max(1, int(round(config.test_fraction * config.rooms)))
    rng = np.random.default_rng(config.seed)
    candidates = [i for i, (k, _) in enumerate(rooms) if k in LIE_KINDS]
    if len(candidates) < n_test + 1 or config.rooms < 2:
        raise ConfigError(f"a corpus of {config.rooms} rooms of kinds {kinds} cannot hold {n_test} test room(s) "
                          f"with every action and still train on one: use --rooms 3 or more with living/bedroom kinds")
    test = set(rng.permutation(candidates)[:n_test].tolist())
    return [RoomPlan(f"{k}_{s}", k, s, "test" if i in test else "train") for i, (k, s) in enumerate(rooms)]


@dataclass(frozen=True)
class BuildReport:
    """The manifest written (deterministic) and the time spent per step (not written)."""

    manifest: dict
    timings_s: dict[str, float]


def build_corpus(config: CorpusConfig, out: str | Path, cache_root: str | Path | None = None,
                 on_progress: ProgressCallback | None = None) -> BuildReport:
    """Build the corpus into `out`, replacing any corpus there; the manifest is written last."""
    out = Path(out)
    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    plans = plan_rooms(config)
    if (out / "frames").exists():
        shutil.rmtree(out / "frames")
    (out / MANIFEST).unlink(missing_ok=True)
    cache_root = cache_root if cache_root is not None else out / "cache"
    body = load_body("anny", "lowres")
    poser = Poser(body)
    meta = {"format": FORMAT, "fps": config.fps, "body": {"name": body.name, "topology": body.topology},
            "joint_names": list(body.joint_names), "bone_names": list(body.bone_names),
            "pose_code": "per-bone 6D local rotations, scenemotion.body.pose_code", "config": config.to_dict()}
    rooms_doc, counts = [], {"train": collections.Counter(), "test": collections.Counter()}
    timings: dict[str, float] = collections.defaultdict(float)
    for n, plan in enumerate(plans):
        if on_progress:
            on_progress(plan.room_id, n, len(plans))
        t0 = time.perf_counter()
        files = make_room(plan.kind, plan.seed, out / "rooms")
        t1 = time.perf_counter()
        pre = preprocess_scene(files.mesh, DEFAULT_PREPROCESS, cache_root=cache_root)
        t2 = time.perf_counter()
        table = room_frames(pre, load_furniture(files.furniture), poser, plan, config)
        t3 = time.perf_counter()
        frames_file = write_room(out, table, meta)
        for step, seconds in (("rooms", t1 - t0), ("preprocess", t2 - t1), ("motion", t3 - t2),
                              ("write", time.perf_counter() - t3)):
            timings[step] += seconds
        counts[plan.split].update(table.actions.tolist())
        rooms_doc.append({"room_id": plan.room_id, "kind": plan.kind, "seed": plan.seed, "split": plan.split,
                          "frames": int(len(table.frames)), "mesh_sha256": sha256_file(files.mesh),
                          "frames_sha256": sha256_file(frames_file), "used_primitives": files.used_primitives})
    sources = {"procedural": sum(r["frames"] for r in rooms_doc)}
    if config.mocap:
        t0 = time.perf_counter()
        for table in mocap_tables(poser, config):
            frames_file = write_room(out, table, meta)
            counts["train"].update(table.actions.tolist())
            rooms_doc.append({"room_id": table.room_id, "kind": "mocap", "seed": None, "split": "train",
                              "frames": int(len(table.frames)), "frames_sha256": sha256_file(frames_file),
                              "source": table.source})
            sources[table.source] = sources.get(table.source, 0) + int(len(table.frames))
        timings["mocap"] = time.perf_counter() - t0
    _check_coverage(counts)
    manifest = {"format": FORMAT, "config": config.to_dict(), "config_digest": config.digest(), "fps": config.fps,
                "rooms": rooms_doc, "label_counts": {k: dict(sorted(v.items())) for k, v in counts.items()},
                "frames": sum(r["frames"] for r in rooms_doc), "sources": sources,
                "body": meta["body"]}
    manifest["digest"] = sha256_json(manifest)  # the frames' sha256 in it: a generator change shows in the digest
    write_json_atomic(out / MANIFEST, manifest)
    if on_progress:
        on_progress("done", len(plans), len(plans))
    return BuildReport(manifest=manifest, timings_s=dict(timings))


def room_frames(pre, layout, poser: Poser, plan: RoomPlan, config: CorpusConfig) -> FrameTable:
    """All episodes of one room as a FrameTable (pose code, 6D orientation, joints, penetration per frame)."""
    rng = np.random.default_rng([config.seed, plan.seed])
    episodes = RoomEpisodes(pre, layout, poser, fps=config.fps, settle_transitions=config.settle_transitions)
    total = config.minutes_per_room * 60.0
    parts = []
    k = 0
    while sum(len(p[3]) for p in parts) < total * config.fps:
        track = episodes.episode(rng, min(config.episode_s, total - sum(len(p[3]) for p in parts) / config.fps))
        local, root, transl, labels = track.arrays()
        parts.append((local, root, transl, labels, np.full(len(labels), f"{plan.room_id}/{k:03d}")))
        k += 1
    local, root, transl, labels, seq = (np.concatenate([p[i] for p in parts]) for i in range(5))
    frame = np.concatenate([np.arange(len(p[3])) for p in parts]).astype(np.int32)
    pose, orient, verts, joints = stored_codes(poser, local, root, transl)
    penetration = np.maximum(-pre.sdf.query(verts).min(axis=1), 0.0)
    return FrameTable(room_id=plan.room_id, split=plan.split, source="procedural", sequence_ids=seq, frames=frame,
                      actions=labels, transl=transl, global_orient=orient, pose=pose, joints=joints,
                      max_penetration_m=penetration)


def stored_codes(poser: Poser, local: np.ndarray, root: np.ndarray,
                 transl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pose code (T, D), 6D orientation (T, 6), and the vertices and joints of the body posed from them.

    Joints and penetration are those of the body as consumers will pose it: from the float32 codes.
    """
    pose = encode(torch.as_tensor(local, dtype=torch.float32))
    orient = rotmat_to_6d(torch.as_tensor(root, dtype=torch.float32))
    verts, joints = poser.fk(decode(pose).numpy(), sixd_to_rotmat(orient).numpy(), transl.astype(np.float32))
    return pose.numpy(), orient.numpy(), verts, joints


#: mocap runs shorter than this are dropped
MIN_MOCAP_RUN_S = 1.0


def mocap_tables(poser: Poser, config: CorpusConfig) -> list[FrameTable]:
    """The CMU clips as train-split tables: labelled frames only, cut into sequences at unlabelled gaps
    and wherever a joint moves faster than `config.max_joint_speed_mps` (jumps, retargeting glitches).

    Without the clips' folder (Debian package assimp-testmodels) there are none, and a warning says so.
    """
    folder = Path(config.mocap_folder)
    if not folder.is_dir():
        warnings.warn(f"{folder} not found (Debian package assimp-testmodels): the corpus has no CMU mocap")
        return []
    tables = []
    for clip in load_cmu_clips(folder, poser.body, fps=config.fps):
        pose, orient, _, joints = stored_codes(poser, clip.local, clip.root, clip.transl)
        speed = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=1) * config.fps
        fast = np.concatenate([[False], speed > config.max_joint_speed_mps])
        keep = (clip.labels != UNLABELLED) & ~fast
        starts = np.flatnonzero(keep & ~np.concatenate([[False], keep[:-1]]))
        seq, frame, index = [], [], []
        for k, a in enumerate(starts):
            b = a
            while b < len(keep) and keep[b]:
                b += 1
            if b - a >= MIN_MOCAP_RUN_S * config.fps:
                index.extend(range(a, b))
                seq.extend([f"{clip.name}/{k:03d}"] * (b - a))
                frame.extend(range(b - a))
        if not index:
            continue
        idx = np.array(index)
        tables.append(FrameTable(room_id=clip.name, split="train", source="cmu", sequence_ids=np.array(seq),
                                 frames=np.array(frame, dtype=np.int32), actions=clip.labels[idx],
                                 transl=clip.transl[idx], global_orient=orient[idx], pose=pose[idx],
                                 joints=joints[idx], max_penetration_m=np.full(len(idx), np.nan)))
    return tables


def _check_coverage(counts: dict[str, collections.Counter]) -> None:
    for split in ("train", "test"):
        missing = [a for a in ("walk", "stand", "sit", "lie", "squat") if counts[split][a] == 0]
        if missing:
            raise ConfigError(f"the {split} split has no {', '.join(missing)} frames: build more rooms or minutes")
    assert set(counts["train"]) | set(counts["test"]) <= set(LABELS)
