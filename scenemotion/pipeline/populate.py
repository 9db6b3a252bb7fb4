"""`populate`: one scene + an action sequence → K people doing it, with every output file (README "Outputs
of populate").

It builds a `RoomJob` and runs it through the one orchestrator (`pipeline.runner.run_room`) with the stage
bodies called in this process on an in-memory store: the same code path as a collection's Prefect tasks.
Sample k draws every random choice from `sample_seed(seed, k)`, so a sample does not depend on how many
others were asked for.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from scenemotion.anchors.actions import check_actions
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig
from scenemotion.errors import ConfigError, ScenemotionError
from scenemotion.ids import scene_id_of
from scenemotion.io.publish import Publisher, is_remote, local_folder, state_mirror
from scenemotion.pipeline.context import SampleCallback
from scenemotion.pipeline.models import PipelineModels, load_pipeline_models
from scenemotion.pipeline.report import record_failure, scenes_recorded
from scenemotion.pipeline.request import RoomJob
from scenemotion.pipeline.results import PopulateResult
from scenemotion.pipeline.runner import InProcess, run_room


def populate(scene: str | Path, actions: Sequence[str], n_samples: int = 1, seed: int = 0,
             config: PopulateConfig = DEFAULT_POPULATE, *, out: str | Path | None = None,
             cache_root: str | Path | None = None, models: PipelineModels | None = None,
             on_stage: SampleCallback | None = None) -> PopulateResult:
    """Fill `scene` (a mesh file) with `n_samples` people doing `actions` in order.

    With `out`, writes the output files and records the sequence in `<out>/report.json` — also when a stage
    fails, as "failed" with the error, before the error is raised again. A sample that cannot be made (its
    anchors out of reach after every retry, say) is reported as failed with its error; the others are made
    and written ("partial"); only when every sample fails does the call raise. The same inputs and seed give
    byte-identical files. `models`: already loaded networks (else loaded from `config`'s checkpoints);
    `on_stage(stage, k)` is called as each sample's stage starts.
    """
    if n_samples < 1:
        raise ConfigError(f"populate: n_samples={n_samples}; ask for at least 1 sample")
    actions = tuple(a.strip() for a in actions if a.strip())
    if not actions:
        raise ConfigError("populate: no actions given; pass e.g. --actions sit,lie,stand")
    scene = Path(scene)
    publish = str(out).rstrip("/") if is_remote(out) else None
    if publish:  # an output store: written into this machine's mirror of it, then published (`io.publish`)
        store = Publisher(publish)
        out = state_mirror(publish)
        for rel in store.glob(f"{scene_id_of(scene)}/*/report.json"):  # what the store holds for this id
            store.pull(rel, out)
        _check_scene_id_free(out, scene)
    elif out is not None:
        out = local_folder(out)
        _check_scene_id_free(out, scene)
    t0 = time.perf_counter()
    room = RoomJob.build(scene, scene_id_of(scene), [actions], n_samples, seed, config, {},
                         out=str(out) if out is not None else None,
                         cache=str(cache_root) if cache_root is not None else None, publish=publish)
    job = room.sequence(actions)
    try:
        if models is None:
            models = load_pipeline_models(config)
        check_actions(actions, models.anchors.pose.actions)
    except ScenemotionError as exc:
        record_failure(job, exc, merge=True)
        raise
    room = replace(room, checkpoints=dict(models.digests))
    runner = InProcess(models, on_stage, timings={"load_models": time.perf_counter() - t0})
    outcome = run_room(room, runner, merge_report=True)
    if outcome.errors:
        raise outcome.errors[job.sequence_id]
    ctx = runner.contexts[job.sequence_id]
    assert ctx.samples is not None and ctx.report is not None
    return PopulateResult(scene_id=room.scene_id, sequence_id=job.sequence_id, actions=actions, seed=int(seed),
                          samples=ctx.samples, report=ctx.report, failures=dict(ctx.failures),
                          out=Path(out) if out is not None else None, scene=ctx.scene_)


def _check_scene_id_free(out: Path, scene: Path) -> None:
    """Raise ConfigError when `<out>/<scene id>/` already holds the outputs of another scene file (two files
    whose names give one id, `a/room.ply` and `b/room.ply`): a second scene never replaces the first."""
    sid = scene_id_of(scene)
    others = {s for s in scenes_recorded(out, sid) if _another_file(s, scene)}
    if others:
        raise ConfigError(f"{out / sid}: already holds the outputs of {sorted(others)[0]}, and {scene} has the same "
                          f"scene id {sid!r}; populate it into another --out, or rename it")


def _another_file(recorded: str, scene: Path) -> bool:
    """Whether the recorded scene is certainly another file than `scene` (a relative path that does not exist
    from here cannot be told apart, so it is not)."""
    if "://" in recorded:
        return True
    other = Path(recorded)
    return other.exists() and scene.exists() and not other.samefile(scene)
