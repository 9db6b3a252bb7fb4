"""`populate`: one scene + an action sequence → K people doing it, with every output file of DESIGN.md.

preprocess (cached) → per sample: anchors → one planned path between consecutive anchors → completion
→ optimisation → body → files. Sample k draws every random choice from `sample_seed(seed, k)`, so a
sample does not depend on how many others were asked for.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import trimesh

from scenemotion.anchors.actions import check_actions
from scenemotion.anchors.sample import Anchors
from scenemotion.completion.context import SceneSurface
from scenemotion.completion.inference import CompletedMotion
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig
from scenemotion.errors import ConfigError, ScenemotionError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.scene import load_scene
from scenemotion.geometry.sdf_torch import TorchSDF
from scenemotion.io.npz import write_npz
from scenemotion.optimize import detect_stance
from scenemotion.pipeline.models import PipelineModels, load_pipeline_models
from scenemotion.pipeline.outputs import sequence_folder, write_frames, write_sample_folder, write_sequence_report
from scenemotion.pipeline.quality import motion_quality
from scenemotion.pipeline.stages import FinalMotion, derive_seed, posed_body, run_anchors, run_completion, \
    run_optimisation, run_planning
from scenemotion.planning.plan import PlannedPath, Planner
from scenemotion.threads import single_thread

StageCallback = Callable[[str, int], None]  # (stage name, sample index)


def sample_seed(seed: int, k: int) -> int:
    """The seed of sample k of a populate call with `seed`."""
    return derive_seed("sample", int(seed), int(k))


def sequence_id(actions: Sequence[str], seed: int) -> str:
    """Folder name of one action sequence and seed, e.g. `sit-lie-stand_seed0`."""
    return f"{'-'.join(actions)}_seed{int(seed)}"


def scene_id_of(scene: str | Path) -> str:
    """Folder-safe id of a scene file: its stem, with anything but letters, digits, `-_.` replaced."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(scene).stem) or "scene"


@dataclass(frozen=True)
class SampleResult:
    """One populated sample: the stage results, the final motion and its numbers."""

    index: int
    seed: int
    anchors: Anchors
    paths: list[PlannedPath]
    completed: CompletedMotion  #: before optimisation
    final: FinalMotion  #: after optimisation (the completed motion when it is off)
    joints: np.ndarray  #: (T, J, 3)
    vertices: np.ndarray  #: (T, V, 3), low-res body
    metrics: dict[str, Any]
    timings_s: dict[str, float]
    folder: Path | None = None

    def arrays(self, models: PipelineModels, export_vertices: bool) -> dict[str, np.ndarray]:
        """The arrays of motion.npz (DESIGN "Outputs of populate"), plus labels and seams."""
        path = np.concatenate([p.xyz for p in self.paths]) if self.paths else self.anchors.transl[0, :1].copy()
        breaks = np.cumsum([0] + [len(p.xy) for p in self.paths])[:-1]
        body = models.body
        out = {"fps": np.float64(self.completed.fps), "transl": self.final.transl,
               "global_orient": self.final.global_orient, "pose": self.final.pose, "joints": self.joints,
               "joint_names": np.array(body.joint_names), "actions": np.array(self.anchors.actions),
               "anchor_frames": self.completed.anchor_frames.astype(np.int64), "path": path.astype(np.float32),
               "path_starts": breaks.astype(np.int64), "frame_actions": self.completed.frame_actions.astype(str),
               "seam_frames": self.completed.seam_frames.astype(np.int64),
               "body_model": np.array(f"{body.name}/{body.topology}"), "seed": np.int64(self.seed)}
        if export_vertices:
            out["vertices"] = self.vertices
            out["faces"] = body.faces.numpy().astype(np.int32)
        return out


@dataclass(frozen=True)
class PopulateResult:
    """Everything one `populate` call made; `report` is this sequence's entry of report.json."""

    scene_id: str
    sequence_id: str
    actions: tuple[str, ...]
    seed: int
    samples: list[SampleResult]
    report: dict[str, Any]
    out: Path | None = None
    scene: PreprocessedScene | None = field(default=None, repr=False)


def stage_seed(sample_seed_: int, stage: str) -> int:
    """The seed of one stage ("anchors", "planning", "completion") of the sample whose seed is `sample_seed_`."""
    return derive_seed(sample_seed_, stage)


def finish_sample(pre: PreprocessedScene, k: int, seed: int, anchors: Anchors, paths: list[PlannedPath],
                  completed: CompletedMotion, final: FinalMotion, config: PopulateConfig, models: PipelineModels,
                  stage_s: dict[str, float]) -> SampleResult:
    """The posed body and quality metrics of sample `k` whose stages have run; `stage_s` holds their timings."""
    t0 = time.perf_counter()
    joints, vertices = posed_body(models.body, final.pose, final.global_orient, final.transl)
    t1 = time.perf_counter()
    stance = detect_stance(models.body, pre.floor, completed.pose, completed.global_orient, completed.transl,
                           completed.fps, config.optim).numpy()
    metrics = motion_quality(pre, models.body, final.transl, final.global_orient, final.pose, vertices,
                             completed.anchor_frames, anchors.transl[0], completed.fps, stance)
    if config.optimize and final.losses_before:
        metrics["before_optimisation"] = motion_quality(
            pre, models.body, completed.transl, completed.global_orient, completed.pose,
            posed_body(models.body, completed.pose, completed.global_orient, completed.transl)[1],
            completed.anchor_frames, anchors.transl[0], completed.fps, stance)
    metrics.update(frames=completed.n_frames, duration_s=round(completed.n_frames / completed.fps, 3),
                   pieces=completed.pieces, path_length_m=round(float(sum(p.length_m for p in paths)), 4))
    timings = {**stage_s, "body": round(t1 - t0, 4), "metrics": round(time.perf_counter() - t1, 4)}
    return SampleResult(index=k, seed=seed, anchors=anchors, paths=paths, completed=completed, final=final,
                        joints=joints, vertices=vertices, metrics=metrics, timings_s=timings)


def _sample(pre: PreprocessedScene, actions: tuple[str, ...], k: int, seed: int, config: PopulateConfig,
            models: PipelineModels, planner: Planner, surface: SceneSurface | None, sdf: TorchSDF, scene_name: str,
            on_stage: StageCallback | None) -> SampleResult:
    timings: dict[str, float] = {}

    def stage(name: str) -> None:
        timings[name] = time.perf_counter()
        if on_stage:
            on_stage(name, k)

    stage("anchors")
    anchors = run_anchors(pre, actions, stage_seed(seed, "anchors"), config, models, scene_name)
    stage("planning")
    paths = run_planning(planner, anchors, stage_seed(seed, "planning"), config)
    stage("completion")
    completed = run_completion(pre, anchors, paths, stage_seed(seed, "completion"), config, models, surface)
    stage("optimisation")
    final = run_optimisation(pre, completed, config, models, sdf)
    stage("body")
    names = list(timings)
    stage_s = {n: round(timings[b] - timings[n], 4) for n, b in zip(names[:-1], names[1:])}
    return finish_sample(pre, k, seed, anchors, paths, completed, final, config, models, stage_s)


def _writers(result: SampleResult, pre: PreprocessedScene, config: PopulateConfig, models: PipelineModels,
             scene_mesh: trimesh.Trimesh | None, title: str) -> list[Callable[[Path], Any]]:
    arrays = result.arrays(models, config.export_vertices)
    writers: list[Callable[[Path], Any]] = [lambda d: write_npz(d / "motion.npz", arrays)]
    faces = models.body.faces.numpy()
    if config.preview:
        from scenemotion.io.preview import write_preview

        path_xy = arrays["path"][:, :2]
        writers.append(lambda d: write_preview(d / "preview.png", pre, path_xy, result.final.transl, result.vertices,
                                               faces, result.completed.anchor_frames, result.anchors.actions,
                                               title=title, fps=result.completed.fps,
                                               global_orient=result.final.global_orient))
    if config.glb:
        from scenemotion.io.glb import write_animated_glb

        writers.append(lambda d: write_animated_glb(d / "motion.glb", scene_mesh, faces, result.vertices,
                                                    result.completed.fps))
    return writers


def write_outputs(out_dir: Path, scene: Path, scene_id: str, seq_id: str, actions: Sequence[str], seed: int,
                  samples: list[SampleResult], pre: PreprocessedScene, config: PopulateConfig,
                  models: PipelineModels) -> list[SampleResult]:
    """Every sample folder and the frame table of one sequence; returns the samples with their folders."""
    mesh = None
    if config.glb:
        sc = load_scene(scene, config.preprocess.up)
        mesh = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
    folder = sequence_folder(out_dir, scene_id, seq_id)
    written = []
    for r in samples:
        title = f"{scene_id}: {', '.join(actions)} (sample {r.index}, seed {seed})"
        f = write_sample_folder(folder / f"sample_{r.index}", _writers(r, pre, config, models, mesh, title))
        written.append(SampleResult(**{**r.__dict__, "folder": f}))
    write_frames(out_dir, scene_id, seq_id, [{"sample": r.index, "transl": r.final.transl,
                                              "global_orient": r.final.global_orient, "pose": r.final.pose,
                                              "joints": r.joints, "frame_actions": r.completed.frame_actions}
                                             for r in written],
                 {"fps": config.completion.fps, "body_model": f"{models.body.name}/{models.body.topology}",
                  "joint_names": list(models.body.joint_names), "scene_id": scene_id, "actions": list(actions)})
    return written


def report_entry(base: dict[str, Any], digests: dict[str, Any], timings: dict[str, float], cache_hit: bool,
                 samples: Sequence[SampleResult], out_dir: Path | None) -> dict[str, Any]:
    """This sequence's entry of report.json (status ok): digests, timings and every sample's metrics."""
    return {**base, "status": "ok", "error": None, "digests": digests,
            "timings_s": {k: round(v, 4) for k, v in timings.items()},
            "preprocess_cache_hit": cache_hit,
            "samples": [{"sample": r.index, "seed": r.seed, "digests": digests, "metrics": r.metrics,
                         "timings_s": r.timings_s,
                         "folder": str(r.folder.relative_to(out_dir)) if (r.folder and out_dir) else None}
                        for r in samples]}


def failed_entry(base: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """This sequence's entry of report.json when a stage raised `exc`."""
    return {**base, "status": "failed", "error": f"{type(exc).__name__}: {exc}", "samples": []}


def sequence_base(scene: str | Path, actions: Sequence[str], seed: int, n_samples: int,
                  config: PopulateConfig) -> dict[str, Any]:
    """The fields every report entry of a sequence starts with."""
    return {"scene": str(scene), "actions": list(actions), "seed": int(seed), "samples_requested": int(n_samples),
            "config_digest": config.digest()}


def populate(scene: str | Path, actions: Sequence[str], n_samples: int = 1, seed: int = 0,
             config: PopulateConfig = DEFAULT_POPULATE, *, out: str | Path | None = None,
             cache_root: str | None = None, models: PipelineModels | None = None,
             on_stage: StageCallback | None = None) -> PopulateResult:
    """Fill `scene` (a mesh file) with `n_samples` people doing `actions` in order.

    With `out`, writes the files of DESIGN.md "Outputs of populate" (see `scenemotion.pipeline.outputs`)
    and records the sequence in `<out>/report.json` — also when a stage fails, as "failed" with the error,
    before the error is raised again. The same inputs and seed give byte-identical files.
    """
    if n_samples < 1:
        raise ConfigError(f"populate: n_samples={n_samples}; ask for at least 1 sample")
    actions = tuple(a.strip() for a in actions if a.strip())
    if not actions:
        raise ConfigError("populate: no actions given; pass e.g. --actions sit,lie,stand")
    scene = Path(scene)
    sid, qid = scene_id_of(scene), sequence_id(actions, seed)
    out_dir = Path(out) if out is not None else None
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    base = sequence_base(scene, actions, seed, n_samples, config)
    try:
        if models is None:
            models = load_pipeline_models(config)
        actions = check_actions(actions, models.anchors.pose.actions)
        timings["load_models"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        pre = preprocess_scene(scene, config.preprocess, cache_root=cache_root)
        timings["preprocess"] = time.perf_counter() - t1
        digests = {"scene_sha256": pre.scene_digest, "config": config.digest(), "checkpoints": dict(models.digests)}
        planner = Planner(pre, config.plan, mapper=models.mapper)
        surface = SceneSurface(pre) if config.completion_method != "linear" else None
        sdf = TorchSDF(pre.sdf)
        with single_thread():
            samples = [_sample(pre, actions, k, sample_seed(seed, k), config, models, planner, surface, sdf,
                               str(scene), on_stage) for k in range(n_samples)]
        if out_dir is not None:
            t2 = time.perf_counter()
            samples = write_outputs(out_dir, scene, sid, qid, actions, seed, samples, pre, config, models)
            timings["export"] = time.perf_counter() - t2
    except ScenemotionError as exc:
        if out_dir is not None:
            write_sequence_report(out_dir, sid, qid, failed_entry(base, exc))
        raise
    timings["total"] = time.perf_counter() - t0
    entry = report_entry(base, digests, timings, bool(pre.cache_hit), samples, out_dir)
    if out_dir is not None:
        write_sequence_report(out_dir, sid, qid, entry)
    return PopulateResult(scene_id=sid, sequence_id=qid, actions=actions, seed=int(seed), samples=samples,
                          report=entry, out=out_dir, scene=pre)
