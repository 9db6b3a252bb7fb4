"""Table 3 and the supplement's physical table on one room: FD and APD of Ours, Ours* (no Path Refiner) and
linear interpolation, without / with the motion optimisation, and non-collision, contact, foot skate and
penetration; plus the room's human motion as the reference rows.

Anchor pairs: candidate j of a room draws an ordered pair of distinct actions the room affords (seed
derive_seed("table3/actions", seed, room, j)) and its anchors; each of its K motions plans its own path and
is completed with its own seed by every method, so the three methods share anchors, paths and intermediate
anchors and differ in completion only. A candidate whose anchors or paths cannot be made is skipped (listed).
The first `opt_pairs` pairs are also optimised: the w/o and w/ columns are over those; "all pairs" is w/o.

APD: per pair, the K motions' world joints resampled to `apd_frames` frames, `metrics.apd`; the mean over
pairs. FD: Gaussian fits (running sums, `stats.RunningGaussian`) of room-independent per-frame features
(`frame_features`) of all synthesized frames against the human test frames; also per frame label (the
w/o and w/ frames of each action against the test frames of the same label), which shows where the
optimisation moves away from the human frames.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Any

import numpy as np
import torch

from scenemotion.anchors.actions import SUPPORT
from scenemotion.anchors.sample import Anchors, sample_anchors
from scenemotion.body.base import posed_body
from scenemotion.body.pose_code import split_heading
from scenemotion.completion.inference import COMPLETION_METHODS, CompletedMotion, anchor_states, complete_sequence
from scenemotion.config import PopulateConfig
from scenemotion.errors import NoPlacementError, UnreachableError
from scenemotion.evaluation.rooms import LoadedRoom, corpus_runs
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.evaluation.stats import PhysicalSums, RunningGaussian, StageTimer, fd_between
from scenemotion.ids import derive_seed
from scenemotion.io.corpus import Corpus
from scenemotion.metrics import apd
from scenemotion.optimize.losses import GridSampleSDF
from scenemotion.optimize.motion import FinalMotion, detect_stance, foot_skate_m, optimize_sequence
from scenemotion.optimize.retime import nearest_frames
from scenemotion.planning.plan import PlannedPath

PAIR_ACTIONS = ("sit", "stand", "lie", "squat")
#: (optimised?, subset): "wo/all" every pair without optimisation; "wo/sub", "w/sub" the optimised pairs
CELLS = ("wo/all", "wo/sub", "w/sub")


def horizontal_speed(transl: np.ndarray, fps: float) -> np.ndarray:
    """Pelvis horizontal speed (T,) m/s of one contiguous motion `transl (T, 3)` (central differences)."""
    if len(transl) < 2:
        return np.zeros(len(transl))
    return np.linalg.norm(np.gradient(np.asarray(transl, np.float64)[:, :2], axis=0), axis=1) * fps


def frame_features(pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray, floor_z: float,
                   fps: float) -> np.ndarray:
    """Room-independent per-frame features (T, D + 8) of one contiguous motion: pose code (T, D), heading-free
    root orientation 6D (T, 6), pelvis height above the floor (T, 1) m, pelvis horizontal speed (T, 1) m/s."""
    _, canonical = split_heading(torch.as_tensor(np.asarray(global_orient), dtype=torch.float32))
    t = np.asarray(transl, np.float64)
    return np.concatenate([np.asarray(pose, np.float64), canonical.numpy().astype(np.float64),
                           (t[:, 2] - floor_z)[:, None], horizontal_speed(t, fps)[:, None]], axis=1)


def resample_frames(x: np.ndarray, n: int) -> np.ndarray:
    """(T, ...) → (n, ...) by linear interpolation in normalised time [0, 1]."""
    x = np.asarray(x, np.float64)
    flat = x.reshape(len(x), -1)
    src, dst = np.linspace(0.0, 1.0, len(x)), np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, flat[:, c]) for c in range(flat.shape[1])], 1).reshape(n, *x.shape[1:])


def vertex_sdf(lookup: GridSampleSDF, vertices: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Scene SDF (T, V) at body vertices (T, V, 3)."""
    with torch.no_grad():
        return np.concatenate([lookup(torch.as_tensor(vertices[s:s + chunk])).numpy().astype(np.float64)
                               for s in range(0, len(vertices), chunk)])


def afforded_actions(room: LoadedRoom, config: PopulateConfig) -> tuple[str, ...]:
    """The pair actions the room has a support surface for (a seat for sit, a bed or sofa for lie)."""
    return tuple(a for a in PAIR_ACTIONS if room.context.support_mask(SUPPORT[a], config.anchors).any())


def draw_pair(room: LoadedRoom, actions: tuple[str, ...], j: int, settings: EvalSettings,
              timer: StageTimer) -> tuple[Anchors, list[list[PlannedPath]]]:
    """Anchor pair candidate j of the room and its K motions' paths; raises NoPlacementError / UnreachableError."""
    config, rid, seed = settings.pipeline, room.spec.room_id, settings.seed
    combos = list(itertools.permutations(actions, 2))
    pick = combos[int(np.random.default_rng(derive_seed("table3/actions", seed, rid, j)).integers(len(combos)))]
    t = time.perf_counter()
    anchors = sample_anchors(room.scene, pick, 1, derive_seed("table3/anchors", seed, rid, j), config.anchors,
                             models=room.models.anchors, body=room.models.body, scene_name=rid)
    timer.add("anchors", t, len(pick), "anchor")
    for name, s in anchors.meta["timings_s"].items():
        if name != "total_s":
            timer.charge(f"anchors: {name.removesuffix('_s')}", s, len(pick), "anchor")
    paths = []
    for k in range(settings.motions_per_pair):
        t = time.perf_counter()
        paths.append(room.planner.plan_through(anchors.transl[0, :, :2], anchors.yaw[0],
                                               derive_seed("table3/planning", seed, rid, j, k), config.plan_method))
        timer.add("planning", t, len(paths[-1]), "path")
    return anchors, paths


class _Cell:
    """One (method, cell) accumulator: FD Gaussian (also per frame label), per-pair APDs, physical sums."""

    def __init__(self) -> None:
        self.gauss, self.apd, self.phys, self.motions = RunningGaussian(), [], PhysicalSums(), 0
        self.by_action: dict[str, RunningGaussian] = {}

    def add_features(self, feats: np.ndarray, labels: np.ndarray | None = None) -> None:
        self.gauss.add(feats)
        self.motions += 1
        if labels is not None:
            add_by_label(self.by_action, feats, labels)

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        out = self.gauss.arrays(prefix)
        for action, g in self.by_action.items():
            out.update(g.arrays(f"{prefix}|{action}"))
        return out


def add_by_label(gaussians: dict[str, RunningGaussian], feats: np.ndarray, labels: np.ndarray) -> None:
    """Add the rows of `feats (T, F)` to the running Gaussian of their frame label `labels (T,)`."""
    labels = np.asarray(labels).astype(str)
    for action in np.unique(labels):
        gaussians.setdefault(str(action), RunningGaussian()).add(feats[labels == action])


def _physical(room: LoadedRoom, cell: _Cell, config: PopulateConfig, motion: CompletedMotion | FinalMotion,
              vertices: np.ndarray, stance: np.ndarray, fps: float) -> np.ndarray:
    """Add one motion's physical numbers to `cell`; returns its SDF (T, V)."""
    sdf = vertex_sdf(room.lookup, vertices)
    skate = foot_skate_m(room.models.body, room.scene.floor, motion.pose, motion.global_orient, motion.transl, fps,
                         stance=stance, config=config.optim)
    cell.phys.add(sdf, skate, room.scene.sdf.region_at(vertices))
    return sdf


def _method_on_pair(room: LoadedRoom, settings: EvalSettings, timer: StageTimer, cells: dict[tuple[str, str], _Cell],
                    method: str, j: int, anchors: Anchors, paths: list[list[PlannedPath]],
                    optimise: bool) -> dict[str, list[float]] | None:
    """Complete pair j's K motions with `method` and add them to its cells (and optimised, to the w/ cells);
    returns the per-frame deepest penetration (m) of the first motion w/o and w/ optimisation when optimised."""
    config, body, rid = settings.pipeline, room.models.body, room.spec.room_id
    cfg = dataclasses.replace(config, completion_method=method)
    fps = config.completion.fps
    joints: dict[str, list[np.ndarray]] = {"wo": [], "w": []}
    trace = None
    states = anchor_states(anchors.actions, anchors.pose[0], anchors.global_orient[0], anchors.transl[0])
    for k, motion_paths in enumerate(paths):
        t = time.perf_counter()
        done = complete_sequence(room.scene, states, motion_paths, room.models.completion, room.models.anchors.pose,
                                 body, cfg.completion, derive_seed("table3/completion", settings.seed, rid, j, k),
                                 method, room.surface if method != "linear" else None)
        t = timer.add(f"completion ({method})", t, 1, "motion")
        jw, verts = posed_body(body, done.pose, done.global_orient, done.transl)
        timer.add("body", t, done.n_frames, "frame")
        joints["wo"].append(resample_frames(jw, settings.apd_frames))
        feats = frame_features(done.pose, done.global_orient, done.transl, room.floor_z, fps)
        cells[method, "wo/all"].add_features(feats)
        if not optimise:
            continue
        labels = np.asarray(done.frame_actions)
        cells[method, "wo/sub"].add_features(feats, labels)
        stance = detect_stance(body, room.scene.floor, done.pose, done.global_orient, done.transl, fps,
                               config.optim).numpy()
        sdf_wo = _physical(room, cells[method, "wo/sub"], config, done, verts, stance, fps)
        t = time.perf_counter()
        final = optimize_sequence(body, room.sdf, room.scene.floor, done.pose, done.global_orient, done.transl,
                                  done.anchor_frames, done.fps, cfg.optim, enabled=cfg.optimize,
                                  held_pose=room.models.held_pose(method))
        timer.add("optimisation", t, 1, "motion")
        if final.times is not None:  # retimed: the stance feet and labels at its frames
            at = nearest_frames(final.times, len(stance))
            stance, labels = stance[at], labels[at]
        jo, vo = posed_body(body, final.pose, final.global_orient, final.transl)
        joints["w"].append(resample_frames(jo, settings.apd_frames))
        cells[method, "w/sub"].add_features(frame_features(final.pose, final.global_orient, final.transl,
                                                           room.floor_z, fps), labels)
        sdf_w = _physical(room, cells[method, "w/sub"], config, final, vo, stance, fps)
        if trace is None:
            trace = {"wo": np.clip(-sdf_wo, 0, None).max(1).tolist(), "w": np.clip(-sdf_w, 0, None).max(1).tolist()}
    groups = [("wo/all", joints["wo"])] + ([("wo/sub", joints["wo"]), ("w/sub", joints["w"])] if optimise else [])
    for c, js in groups:
        cells[method, c].apd.append(apd(np.stack(js).reshape(len(js), settings.apd_frames, -1)))
    return trace


def motion_table_room(room: LoadedRoom, settings: EvalSettings,
                      timer: StageTimer) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Table 3 and physical-table sums of one room: (JSON-able part, FD running sums as npz members)."""
    config, body, rid = settings.pipeline, room.models.body, room.spec.room_id
    cells = {(m, c): _Cell() for m in COMPLETION_METHODS for c in CELLS}
    part: dict[str, Any] = {"room_id": rid, "pairs": 0, "opt_pairs": settings.opt_pairs, "skipped": [],
                            "pair_actions": {}, "trace": {}}
    actions = afforded_actions(room, config)
    if len(actions) < 2:
        part["skipped"].append(f"room {rid}: affords only {list(actions)}; a pair needs two distinct actions")
    j = 0
    while len(actions) >= 2 and part["pairs"] < settings.motion_pairs and j < 3 * settings.motion_pairs + 10:
        try:
            anchors, paths = draw_pair(room, actions, j, settings, timer)
        except (NoPlacementError, UnreachableError) as exc:
            part["skipped"].append(f"candidate {j}: {type(exc).__name__}: {exc}")
            j += 1
            continue
        key = "-".join(anchors.actions)
        part["pair_actions"][key] = part["pair_actions"].get(key, 0) + 1
        for m in COMPLETION_METHODS:
            trace = _method_on_pair(room, settings, timer, cells, m, j, anchors, paths,
                                    optimise=part["pairs"] < settings.opt_pairs)
            if trace is not None and m not in part["trace"]:  # the per-frame penetration plot: the first one
                part["trace"][m] = trace
        part["pairs"] += 1
        j += 1
    part["cells"] = {f"{m}|{c}": {"apd": cell.apd, "motions": cell.motions, "frames": cell.gauss.n,
                                  "physical": cell.phys.to_json()} for (m, c), cell in cells.items()}
    part["apd_norm"] = float(np.sqrt(settings.apd_frames * len(body.joint_names)))
    arrays = {k: v for (m, c), cell in cells.items() for k, v in cell.arrays(f"{m}|{c}").items()}
    part["actions"] = sorted({a for cell in cells.values() for a in cell.by_action})
    if room.reference is not None and len(room.reference):
        gauss, phys, by_action = reference_stats(room, room.reference, config, config.completion.fps)
        part["reference"] = {"physical": phys.to_json(), "frames": gauss.n, "runs": phys.motions}
        arrays.update(gauss.arrays("reference|test"))
        for action, g in by_action.items():
            arrays.update(g.arrays(f"reference|test|{action}"))
    return part, arrays


def reference_stats(room: LoadedRoom, frames: Corpus, config: PopulateConfig,
                    fps: float) -> tuple[RunningGaussian, PhysicalSums, dict[str, RunningGaussian]]:
    """The room's human frames: their FD running sums (all, and per action label), physical sums (foot skate
    per contiguous run)."""
    gauss, phys, by_action = RunningGaussian(), PhysicalSums(), {}
    for r in corpus_runs(frames):
        pose, orient, transl = (np.ascontiguousarray(a[r]) for a in (frames.pose, frames.global_orient,
                                                                     frames.transl))
        feats = frame_features(pose, orient, transl, room.floor_z, fps)
        gauss.add(feats)
        add_by_label(by_action, feats, frames.action[r])
        _, verts = posed_body(room.models.body, pose, orient, transl)
        skate = foot_skate_m(room.models.body, room.scene.floor, pose, orient, transl, fps, config=config.optim) \
            if len(r) > 1 else None
        phys.add(vertex_sdf(room.lookup, verts), skate, room.scene.sdf.region_at(verts))
    return gauss, phys, by_action


#: an action's FD in the per-action breakdown needs at least this many frames on either side
MIN_ACTION_FRAMES = 50


def corpus_gaussian(frames: Corpus, floors: dict[str, float], fps: float) -> RunningGaussian:
    """FD running sums of corpus frames of many rooms (`floors`: room id → floor height; others 0)."""
    gauss = RunningGaussian()
    for r in corpus_runs(frames):
        gauss.add(frame_features(frames.pose[r], frames.global_orient[r], frames.transl[r],
                                 floors.get(str(frames.room_id[r[0]]), 0.0), fps))
    return gauss


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _pooled_gaussian(arrays: list[dict[str, np.ndarray]], prefix: str) -> RunningGaussian:
    out = RunningGaussian()
    for a in arrays:
        out.merge(RunningGaussian.from_arrays(a, prefix))
    return out


def pool(parts: list[dict[str, Any]], arrays: list[dict[str, np.ndarray]],
         train: RunningGaussian | None = None) -> dict[str, Any] | None:
    """Table 3 and the physical table over rooms (`arrays[i]`: room i's FD running sums); FD pools the frames of
    every room against every room's human test frames; None when empty. `train`: the corpus train frames,
    for the FD reference row."""
    if not parts:
        return None
    test = _pooled_gaussian(arrays, "reference|test")
    fd = lambda g: fd_between(g, test)  # noqa: E731 - None without human reference frames
    norm = parts[0]["apd_norm"]
    rows, physical = [], []
    actions = sorted({a for p in parts for a in p.get("actions", [])})
    test_by_action = {a: _pooled_gaussian(arrays, f"reference|test|{a}") for a in actions}
    for m in COMPLETION_METHODS:
        cells = {c: [p["cells"][f"{m}|{c}"] for p in parts] for c in CELLS}
        apds = {c: [v for cell in cells[c] for v in cell["apd"]] for c in CELLS}
        gauss = {c: _pooled_gaussian(arrays, f"{m}|{c}") for c in CELLS}
        by_action = {}
        for action, ref in test_by_action.items():
            got = {c: _pooled_gaussian(arrays, f"{m}|{c}|{action}") for c in ("wo/sub", "w/sub")}
            if min(ref.n, got["wo/sub"].n, got["w/sub"].n) >= MIN_ACTION_FRAMES:
                by_action[action] = {"fd_wo": fd_between(got["wo/sub"], ref), "fd_w": fd_between(got["w/sub"], ref),
                                     "frames_wo": got["wo/sub"].n, "frames_w": got["w/sub"].n,
                                     "test_frames": ref.n}
        rows.append({"method": m, "fd_wo": fd(gauss["wo/sub"]), "fd_w": fd(gauss["w/sub"]), "fd_by_action": by_action,
                     "apd_wo": _mean(apds["wo/sub"]), "apd_w": _mean(apds["w/sub"]),
                     "fd_wo_all": fd(gauss["wo/all"]), "apd_wo_all": _mean(apds["wo/all"]),
                     "apd_rms_m": {c: (_mean(apds[c]) / norm if apds[c] else None) for c in CELLS},
                     "motions": {c: sum(cell["motions"] for cell in cells[c]) for c in CELLS},
                     "frames": {c: sum(cell["frames"] for cell in cells[c]) for c in CELLS}})
        sums = {c: PhysicalSums.total(cell["physical"] for cell in cells[c]) for c in ("wo/sub", "w/sub")}
        physical.append({"method": m, "wo": sums["wo/sub"].values(), "w": sums["w/sub"].values(),
                         "motions": sums["wo/sub"].motions, "frames": sums["wo/sub"].frames})
    refs = [p["reference"] for p in parts if "reference" in p]
    ref_phys = PhysicalSums.total(r["physical"] for r in refs)
    reference = {"test_frames": test.n, "runs": ref_phys.motions, "physical": ref_phys.values() if refs else None,
                 "fd_train_vs_test": fd_between(train, test) if train is not None else None,
                 "train_frames": train.n if train is not None else 0}
    return {"rows": rows, "physical": physical, "reference": reference,
            "pairs": sum(p["pairs"] for p in parts),
            "opt_pairs": sum(min(p["pairs"], p.get("opt_pairs", 0)) for p in parts),
            "pair_actions": {p["room_id"]: p["pair_actions"] for p in parts},
            "skipped": [f"{p['room_id']}: {s}" for p in parts for s in p["skipped"]],
            "trace": next(({"room_id": p["room_id"], **p["trace"]} for p in parts if p["trace"]), None)}
