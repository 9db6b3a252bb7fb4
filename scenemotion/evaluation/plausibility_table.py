"""Plausibility on one room, as a user meets it: whole `populate` sequences of `settings.plausibility_actions`
(lie left out where nothing in the room affords it; an action the placement finds no place for is a failure,
and the sequence is made again without it), one per seed, measured as report.json measures every
sample (`pipeline.quality`): reachability failures, the right furniture per action, non-collision, frames
5 cm deep in the scene or outside the room, floating frames, contact within 2 cm, the largest vertex move,
the support of the body at each anchor, and the gait of the steady walking (`metrics.gait`).

Anchor furniture is judged twice where it can be: by the room's semantics (report.json's
`semantic_ok`) and, for rooms with a furniture list, by the furniture item under the anchor's contact
point (the sofa, the bed...; `anchors_table`'s rule, independent of the labels the pipeline read).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenemotion.anchors.actions import ALLOWED_LABELS
from scenemotion.errors import NoPlacementError, ScenemotionError
from scenemotion.evaluation.rooms import LoadedRoom
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.metrics.gait import (
    SUMMARY_FIELDS,
    leg_length_m,
    motion_gait_stats,
    steady_walking,
    summarize_gait,
)
from scenemotion.pipeline.populate import populate
from scenemotion.pipeline.results import SampleResult

#: frame-weighted shares pooled over samples (keys of a sample's report metrics)
FRAME_SHARES = ("non_collision", "deep_penetration", "outside_room", "floating_frames", "unsupported_frames",
                "contact_2cm")


def room_actions(room: LoadedRoom, actions: Sequence[str]) -> tuple[str, ...]:
    """`actions` without "lie" when the room affords no lying (no bed or sofa surface the placement accepts)."""
    if "lie" not in actions:
        return tuple(actions)
    from scenemotion.config import DEFAULT_ANCHORS

    can_lie = bool(room.context.support_mask("bed", DEFAULT_ANCHORS).any())
    return tuple(a for a in actions if a != "lie" or can_lie)


def _furniture_label(room: LoadedRoom, xy: np.ndarray) -> str | None:
    """The label of the furniture item whose footprint (grown 5 cm) holds `xy`, "floor" for none, None
    without a furniture list."""
    if room.furniture is None:
        return None
    import shapely

    point = shapely.Point(float(xy[0]), float(xy[1]))
    for item in room.furniture.items:
        if shapely.Polygon(item.footprint).buffer(0.05).contains(point):
            return item.label
    return "floor"


def _gait_segments(sample: SampleResult, room: LoadedRoom) -> list[dict[str, float]]:
    body = room.models.body
    fps = sample.completed.fps
    labels = steady_walking(sample.joints, sample.completed.frame_actions, body.joint_names, fps, room.floor_z,
                            float(body.rest_transl[2]))
    stats = motion_gait_stats(sample.joints, labels, body.joint_names, fps, room.floor_z,
                              leg_length_m(body.joint_names, body.rest_joints.detach().cpu().numpy()))
    return [{k: (float(getattr(g, k)) if np.isfinite(getattr(g, k)) else None) for k in SUMMARY_FIELDS} for g in stats]


def plausibility_room(room: LoadedRoom, settings: EvalSettings,
                      cache_root: str | Path | None = None) -> dict[str, Any]:
    """The room's part of the plausibility table (module docstring): sums to pool over rooms, failures with
    their errors, per-action anchor counts and the gait of every steady walking run."""
    actions = room_actions(room, settings.plausibility_actions)
    config = dataclasses.replace(settings.pipeline, glb=False, preview=False)
    out: dict[str, Any] = {"actions": list(actions), "sequences": 0, "failed_sequences": [], "samples": 0,
                           "failed_samples": [], "frames": 0, "sums": {k: 0.0 for k in FRAME_SHARES},
                           "max_vertex_move_m": [], "anchors": {}, "gait": []}
    for s in range(settings.plausibility_seeds):
        seed = settings.seed + s
        out["sequences"] += 1
        todo = actions
        res = None
        while res is None and todo:
            try:
                res = populate(room.spec.mesh, todo, 1, seed, config, cache_root=cache_root, models=room.models)
            except NoPlacementError as exc:  # the room affords no such action: a failure, and the rest measured
                out["failed_sequences"].append({"seed": seed, "error": f"{type(exc).__name__}: {exc}"})
                todo = tuple(a for a in todo if a != exc.action)
            except ScenemotionError as exc:
                out["failed_sequences"].append({"seed": seed, "error": f"{type(exc).__name__}: {exc}"})
                break
        if res is None:
            continue
        out["failed_samples"] += [{"seed": seed, "sample": k, "stage": f.stage, "error": f.error}
                                  for k, f in res.failures.items()]
        for sample in res.samples:
            m = sample.metrics
            out["samples"] += 1
            out["frames"] += int(m["frames"])
            for key in FRAME_SHARES:
                out["sums"][key] += float(m[key]) * int(m["frames"])
            out["max_vertex_move_m"].append(float(m["max_vertex_move_m"]))
            for i, a in enumerate(m["anchors"]):
                cell = out["anchors"].setdefault(a["action"], {"n": 0, "semantic_known": 0, "semantic_ok": 0,
                                                               "furniture_known": 0, "furniture_ok": 0,
                                                               "resting": 0.0, "lifted_m": []})
                cell["n"] += 1
                cell["resting"] += float(a["resting"])
                cell["lifted_m"].append(float(a["lifted_m"]))
                if a["semantic_ok"] is not None:
                    cell["semantic_known"] += 1
                    cell["semantic_ok"] += int(a["semantic_ok"])
                label = _furniture_label(room, sample.anchors.contact_xy[0, i])
                if label is not None:
                    cell["furniture_known"] += 1
                    cell["furniture_ok"] += int(label in ALLOWED_LABELS.get(a["action"], ()))
            out["gait"] += _gait_segments(sample, room)
    return out


def _share(num: float, den: float) -> float | None:
    return float(num / den) if den else None


def pool(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The plausibility table over rooms: frame-weighted shares, failure counts, per-action anchor rates and
    the medians of the gait statistics over every steady walking run."""
    if not parts:
        return {}
    frames = sum(p["frames"] for p in parts)
    moves = [m for p in parts for m in p["max_vertex_move_m"]]
    actions: dict[str, dict[str, Any]] = {}
    for p in parts:
        for a, c in p["anchors"].items():
            cell = actions.setdefault(a, {"n": 0, "semantic_known": 0, "semantic_ok": 0, "furniture_known": 0,
                                          "furniture_ok": 0, "resting": 0.0, "lifted_m": []})
            for k in ("n", "semantic_known", "semantic_ok", "furniture_known", "furniture_ok", "resting"):
                cell[k] += c[k]
            cell["lifted_m"] += c["lifted_m"]
    per_action = {a: {"anchors": c["n"], "semantic": _share(c["semantic_ok"], c["semantic_known"]),
                      "furniture": _share(c["furniture_ok"], c["furniture_known"]),
                      "resting": _share(c["resting"], c["n"]),
                      "lifted_max_m": max(c["lifted_m"]) if c["lifted_m"] else None,
                      "lifted_over_10cm": _share(sum(x > 0.1 for x in c["lifted_m"]), len(c["lifted_m"]))}
                  for a, c in sorted(actions.items())}
    segments = [g for p in parts for g in p["gait"]]
    gait = _gait_summary(segments)
    failed = [{"room": p["room_id"], **f} for p in parts for f in p["failed_sequences"]]
    failed_samples = [{"room": p["room_id"], **f} for p in parts for f in p["failed_samples"]]
    return {"rooms": len(parts), "sequences": sum(p["sequences"] for p in parts), "samples": sum(p["samples"]
                                                                                                for p in parts),
            "frames": frames, "failed_sequences": failed, "failed_samples": failed_samples,
            "reachability_failures": sum("Unreachable" in f["error"] or "reach" in f["error"]
                                         for f in failed + failed_samples),
            **{k: _share(sum(p["sums"][k] for p in parts), frames) for k in FRAME_SHARES},
            "max_vertex_move_m": max(moves) if moves else None,
            "median_max_vertex_move_m": float(np.median(moves)) if moves else None,
            "per_action": per_action, "gait": gait}


def _gait_summary(segments: Sequence[dict[str, float]]) -> dict[str, float | None]:
    """Median of each gait statistic over runs (NaN ignored; None where no run tells it), plus run counts."""
    out: dict[str, float | None] = {}
    for k in SUMMARY_FIELDS:
        vals = np.array([s[k] for s in segments if s[k] is not None], np.float64)
        vals = vals[np.isfinite(vals)]
        out[k] = float(np.median(vals)) if len(vals) else None
    out["segments"] = float(len(segments))
    out["seconds"] = float(sum(s["duration_s"] or 0.0 for s in segments))
    return out


def gait_summary_of(stats: Sequence[Any]) -> dict[str, float | None]:
    """`_gait_summary` of `GaitStats` objects (the reference columns: corpus walks, mocap clips)."""
    s = summarize_gait(stats)
    return {k: (float(v) if np.isfinite(v) else None) for k, v in s.items()}


def gait_reference(corpus: str | Path | None, body: Any) -> dict[str, Any]:
    """The gait columns beside the synthesized one: the CMU walking clips the corpus uses (when the Debian
    package with them is installed) and the corpus' own walks (its train split, procedural rooms), measured
    with the same statistics; a column that cannot be made says why."""
    from scenemotion.io.corpus import MANIFEST, load_corpus

    names = list(body.joint_names)
    leg = leg_length_m(names, body.rest_joints.detach().cpu().numpy())
    out: dict[str, Any] = {"columns": {}, "notes": {}}
    try:
        from scenemotion.datasets.mocap import load_cmu_clips

        stats = []
        for clip in load_cmu_clips(body=body):  # retargeted clips stand on z = 0
            stats += motion_gait_stats(clip.joints, clip.labels, names, clip.fps, 0.0, leg)
        out["columns"]["CMU mocap"] = gait_summary_of(stats)
    except (ScenemotionError, OSError, ImportError) as exc:
        out["notes"]["CMU mocap"] = f"{type(exc).__name__}: {exc}"
    if corpus is not None and (Path(corpus) / MANIFEST).is_file():
        c = load_corpus(corpus, "train")
        c = c.select(c.source == "procedural")
        key = np.char.add(np.char.add(c.room_id.astype(str), "/"), c.sequence_id.astype(str))
        breaks = np.flatnonzero((key[1:] != key[:-1]) | (np.diff(c.frame) != 1)) + 1
        bounds = np.concatenate([[0], breaks, [len(key)]]).astype(int)
        fps = float(c.meta["fps"])
        stats = []
        for a, b in zip(bounds[:-1], bounds[1:]):
            stats += motion_gait_stats(c.joints[a:b], c.action[a:b], names, fps, None, leg)
        out["columns"]["corpus"] = gait_summary_of(stats)
    else:
        out["notes"]["corpus"] = f"no corpus at {corpus}" if corpus is not None else "no corpus given"
    return out
