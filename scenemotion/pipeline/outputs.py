"""The files of `populate` (README "Outputs of populate"), each written atomically.

    <out>/<scene_id>/<sequence_id>/sample_<k>/motion.npz    arrays of one sample (keys: MOTION_KEYS)
    <out>/<scene_id>/<sequence_id>/sample_<k>/preview.png   top view + side views at the anchors
    <out>/<scene_id>/<sequence_id>/sample_<k>/motion.glb    the skinned, animated body (Blender opens it)
    <out>/<scene_id>/<sequence_id>/sample_<k>/motion.bvh    the skeleton's motion, y-up, for BVH tools
    <out>/<scene_id>/room.glb                               the room, once per scene, that motion.glb refers to
    <out>/<scene_id>/<sequence_id>/report.json              this sequence: status, error, per-sample metrics
    <out>/frames/scene=<scene_id>/<sequence_id>.parquet     a row per frame of every sample (hive-partitioned)
    <out>/report.json                                       every sequence report of `<out>`, merged per scene

(the two reports: `scenemotion.pipeline.report`).
A sample folder is assembled under a temporary name and renamed into place when complete, so a
failure leaves no partial sample; a rerun replaces the folder whole, and removes the staging entries a
killed run left in the sequence's folders (one writer per sequence folder at a time).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
import trimesh

from scenemotion.body.base import BodyModel
from scenemotion.config import PopulateConfig
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.scene import load_scene
from scenemotion.io.atomic import remove_stale_temps
from scenemotion.io.conventions import conventions, conventions_json
from scenemotion.io.frame_table import frames_file, write_frames
from scenemotion.io.npz import write_npz

if TYPE_CHECKING:  # annotations only
    from scenemotion.pipeline.results import SampleResult

log = logging.getLogger(__name__)

MOTION_KEYS = ("fps", "transl", "global_orient", "pose", "joints", "joint_names", "joint_parents", "actions",
               "anchor_frames", "frame_actions", "path", "body_model", "conventions")


def sequence_folder(out: str | Path, scene_id: str, sequence_id: str) -> Path:
    return Path(out) / scene_id / sequence_id


def write_sample_folder(folder: Path, writers: Sequence[Callable[[Path], Any]]) -> Path:
    """Run each writer on a fresh staging folder, then move it to `folder` (replacing an old one whole)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    stage = folder.parent / f".{folder.name}.tmp-{uuid.uuid4().hex[:8]}"
    stage.mkdir()
    try:
        for write in writers:
            write(stage)
        old = None
        if folder.exists():
            old = folder.parent / f".{folder.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(folder, old)
        os.replace(stage, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return folder


def motion_arrays(result: SampleResult, body: BodyModel, export_vertices: bool) -> dict[str, np.ndarray]:
    """The arrays of one sample's motion.npz (README "Outputs of populate"), plus labels and seams; `conventions`
    (JSON, `io.conventions`) and `joint_parents` make the file readable without the README."""
    paths = result.paths
    path = np.concatenate([p.xyz for p in paths]) if paths else result.anchors.transl[0, :1].copy()
    breaks = np.cumsum([0] + [len(p.xy) for p in paths])[:-1]
    out = {"fps": np.float64(result.completed.fps), "transl": result.final.transl,
           "global_orient": result.final.global_orient, "pose": result.final.pose, "joints": result.joints,
           "joint_names": np.array(body.joint_names), "actions": np.array(result.anchors.actions),
           "anchor_frames": result.completed.anchor_frames.astype(np.int64), "path": path.astype(np.float32),
           "path_starts": breaks.astype(np.int64), "frame_actions": result.completed.frame_actions.astype(str),
           "seam_frames": result.completed.seam_frames.astype(np.int64),
           "body_model": np.array(body.model_id), "seed": np.int64(result.seed),
           "joint_parents": np.array([-1, *body.parents[1:]], dtype=np.int64),
           "conventions": np.array(conventions_json(body.joint_names, body.parents, result.completed.fps,
                                                    body.model_id))}
    if export_vertices:
        out["vertices"] = result.vertices
        out["faces"] = body.faces.numpy().astype(np.int32)
    return out


def label_extras(result: SampleResult) -> dict[str, Any]:
    """The labels of one sample for glTF `extras`: per-frame actions, their runs, anchors and actions."""
    labels = [str(a) for a in result.completed.frame_actions]
    runs: list[dict[str, Any]] = []
    for f, a in enumerate(labels):
        if runs and runs[-1]["label"] == a:
            runs[-1]["end"] = f + 1
        else:
            runs.append({"label": a, "start": f, "end": f + 1})
    return {"actions": [str(a) for a in result.anchors.actions],
            "anchor_frames": [int(f) for f in result.completed.anchor_frames], "frame_actions": labels,
            "label_runs": runs, "seed": int(result.seed)}


def _glb_writer(result: SampleResult, config: PopulateConfig, body: BodyModel, rig: Any,
                scene_mesh: trimesh.Trimesh | None) -> Callable[[Path], Any]:
    """The writer of one sample's motion.glb: skinned (default) or one morph target per frame."""
    if config.glb_format == "morph":
        from scenemotion.render.glb import write_animated_glb

        room = scene_mesh if config.glb_room == "embed" else None
        return lambda d: write_animated_glb(d / "motion.glb", room, body.faces.numpy(), result.vertices,
                                            result.completed.fps)
    from scenemotion.render.room_glb import ROOM_REFERENCE
    from scenemotion.render.skinned import write_skinned_glb

    final, fps = result.final, result.completed.fps
    # the file's own body: the pipeline's, or its full topology (`glb_full_body`), whose skeleton it then has
    extras = {"room": ROOM_REFERENCE if config.glb_room == "separate" else "embedded", **label_extras(result),
              "conventions": conventions(rig.joint_names, rig.parents, fps, rig.body_model)}
    room = scene_mesh if config.glb_room == "embed" else None
    return lambda d: write_skinned_glb(d / "motion.glb", rig, final.pose, final.global_orient, final.transl, fps,
                                       extras=extras, room=room)


def _writers(result: SampleResult, pre: PreprocessedScene, config: PopulateConfig, body: BodyModel,
             scene_mesh: trimesh.Trimesh | None, title: str, rigs: dict[str, Any]) -> list[Callable[[Path], Any]]:
    """The file writers of one sample folder, in order: npz, preview, glb, bvh (those the config asks for)."""
    arrays = motion_arrays(result, body, config.export_vertices)
    writers: list[Callable[[Path], Any]] = [lambda d: write_npz(d / "motion.npz", arrays)]
    faces = body.faces.numpy()
    if config.preview:
        from scenemotion.render.preview import write_preview

        path_xy = arrays["path"][:, :2]
        writers.append(lambda d: write_preview(d / "preview.png", pre, path_xy, result.final.transl, result.vertices,
                                               faces, result.completed.anchor_frames, result.anchors.actions,
                                               title=title, fps=result.completed.fps,
                                               global_orient=result.final.global_orient))
    if body.name == "smplx":
        from scenemotion.body.smplx_retarget import amass_arrays, write_amass_npz

        amass = amass_arrays(body, result.final.pose, result.final.global_orient, result.final.transl,
                             result.completed.fps)
        writers.append(lambda d: write_amass_npz(d / "motion_amass.npz", amass))
    if config.glb and (config.glb_format == "morph" or "glb" in rigs):
        writers.append(_glb_writer(result, config, body, rigs.get("glb"), scene_mesh))
    if config.bvh and "body" in rigs:
        from scenemotion.render.bvh_export import write_bvh

        final = result.final
        writers.append(lambda d: write_bvh(d / "motion.bvh", rigs["body"], final.pose, final.global_orient,
                                           final.transl, result.completed.fps))
    return writers


def _rigs(config: PopulateConfig, body: BodyModel) -> dict[str, Any]:
    """The skin rigs the writers need: "body" (BVH, and the glTF by default) and "glb" (the glTF's mesh)."""
    if not (config.bvh or (config.glb and config.glb_format == "skinned")):
        return {}
    if body.name != "anny":
        log.warning("%s: skinned motion.glb and motion.bvh are written for Anny's skeleton only; skipped "
                    "(motion_amass.npz holds the SMPL-X motion)", body.model_id)
        return {}
    from scenemotion.render.skinned import rig_from_body

    rigs = {"body": rig_from_body(body)}
    rigs["glb"] = rigs["body"]
    if config.glb and config.glb_full_body and config.body.export_topology != body.topology:
        from scenemotion.body.factory import body_from_config

        rigs["glb"] = rig_from_body(body_from_config(config.body, export=True))
    return rigs


def _scene_mesh(scene_file: Path, up: str) -> trimesh.Trimesh:
    """The scene as the glTF writers take it: its z-up vertices and faces, unprocessed."""
    sc = load_scene(scene_file, up)
    return trimesh.Trimesh(sc.vertices, sc.faces, process=False)


def ensure_room_glb(out: Path, scene_file: Path, scene_id: str, scene_sha256: str, config: PopulateConfig) -> Path:
    """`<out>/<scene_id>/room.glb`, written only when missing or made from another scene file (sha256, up axis)."""
    from scenemotion.render.room_glb import ROOM_FILE, room_is_current, room_source, write_room_glb

    path = Path(out) / scene_id / ROOM_FILE
    source = room_source(scene_sha256, Path(scene_file).name, config.preprocess.up)
    if not room_is_current(path, source):
        write_room_glb(path, _scene_mesh(scene_file, config.preprocess.up), source)
        log.info("wrote %s", path)
    return path


def write_outputs(out: Path, scene_file: Path, scene_id: str, sequence_id: str, actions: Sequence[str], seed: int,
                  samples: list[SampleResult], pre: PreprocessedScene, config: PopulateConfig,
                  body: BodyModel) -> list[SampleResult]:
    """Every sample folder and the frame table of one sequence; returns the samples with their folders."""
    rigs = _rigs(config, body)
    glb = config.glb and (config.glb_format == "morph" or "glb" in rigs)
    mesh = None
    if glb and config.glb_room == "embed":
        mesh = _scene_mesh(scene_file, config.preprocess.up)
    elif glb and samples:
        ensure_room_glb(out, scene_file, scene_id, pre.scene_digest, config)
    folder = sequence_folder(out, scene_id, sequence_id)
    started = time.time()
    for stale in (folder, frames_file(out, scene_id, sequence_id).parent):
        for entry in remove_stale_temps(stale, before=started):
            log.info("removed %s, left behind by a killed run", entry)
    written = []
    for r in samples:
        title = f"{scene_id}: {', '.join(actions)} (sample {r.index}, seed {seed})"
        f = write_sample_folder(folder / f"sample_{r.index}", _writers(r, pre, config, body, mesh, title, rigs))
        written.append(dataclasses.replace(r, folder=f))
    _remove_unlisted_samples(folder, {r.folder.name for r in written if r.folder is not None})
    write_frames(out, scene_id, sequence_id, [{"sample": r.index, "transl": r.final.transl,
                                               "global_orient": r.final.global_orient, "pose": r.final.pose,
                                               "joints": r.joints, "frame_actions": r.completed.frame_actions,
                                               **r.frames}
                                              for r in written],
                 {"fps": config.completion.fps, "body_model": body.model_id,
                  "joint_names": list(body.joint_names), "joint_parents": list(body.parents), "scene_id": scene_id,
                  "actions": list(actions)})
    return written


def _remove_unlisted_samples(folder: Path, kept: set[str]) -> None:
    """Remove the `sample_<k>` folders of an earlier run that this run did not make (it asked for fewer
    samples, or they failed this time): a sequence's folders, frame rows and report are always one run's."""
    for old in sorted(folder.glob("sample_*")):
        if old.is_dir() and old.name not in kept:
            shutil.rmtree(old, ignore_errors=True)
