"""The `scenemotion` command line: thin wrappers over the library, one line per error, exit code 2.

Commands: `populate` (the whole pipeline), `collection` (many rooms on Dask, through Prefect), `preprocess` (scene → cached SDF, maps, BPS), `make-room`
(procedural furnished room), `corpus build` (training corpus), `anchors` (stage 1), `plan` (stage 2),
`evaluate` (the paper's tables on rooms unseen in training), `browse` (OUT/index.html, the dataset browser).
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, List, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from scenemotion.config import DEFAULT_CORPUS, DEFAULT_PREPROCESS, UpAxis
from scenemotion.errors import ScenemotionError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Diverse, natural, scene-aware human motion in 3D indoor scenes.")
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


def _cache_root(value: str | None) -> str:
    """The `--cache` value, else `$SCENEMOTION_CACHE`, else `~/.cache/scenemotion`."""
    from scenemotion.geometry.cache import default_cache_root

    return value or default_cache_root()


def cache_option(help_text: str = "Scene cache root: a folder or an fsspec URI (default $SCENEMOTION_CACHE, "
                                  "else ~/.cache/scenemotion).") -> Any:
    """The `--cache` option of every command that preprocesses scenes; its value is never empty."""
    return typer.Option(None, "--cache", help=help_text, callback=_cache_root)


def _user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Print a ScenemotionError as one line (no traceback) and exit with its code."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ScenemotionError as exc:
            err_console.print(f"[bold red]error:[/] {exc}")
            raise typer.Exit(exc.exit_code)

    return wrapper


#: the body options of the commands that run the networks (`populate`, `anchors`, `collection`)
BODY_OPTION = typer.Option("anny", "--body", help="Body of the outputs: anny, or smplx with --body-model-path "
                           "(the networks run on Anny; the motion is retargeted, see docs/design.md).")
BODY_PATH_OPTION = typer.Option(None, "--body-model-path", help="SMPL-X: your SMPLX_<GENDER>.npz, or the folder "
                                "holding it (or its smplx/ folder).")
GENDER_OPTION = typer.Option("neutral", "--gender", help="SMPL-X model: neutral, male or female.")


def _body_config(body: str, model_path: Path | None, gender: str) -> Any:
    """The `BodyConfig` of the body options, its SMPL-X model loaded once here so that a missing or unreadable
    file is one line and exit 2 before anything runs."""
    from scenemotion.body import load_body
    from scenemotion.config import BodyConfig
    from scenemotion.errors import BodyModelError, UnknownBodyModelError

    if body not in ("anny", "smplx"):
        raise UnknownBodyModelError("model", body, ("anny", "smplx"))
    if body == "anny":
        return BodyConfig()
    if gender not in ("neutral", "male", "female"):
        raise BodyModelError(f"--gender {gender}: use neutral, male or female")
    if model_path is None:
        raise BodyModelError("--body smplx needs --body-model-path: your SMPLX_<GENDER>.npz or the folder holding it")
    path = str(Path(model_path).expanduser().resolve())
    load_body("smplx", model_path=path, gender=gender)
    return BodyConfig(name="smplx", smplx_model_path=path, smplx_gender=gender)

def _retarget_anchors(anchors: Any, body_config: Any) -> Any:
    """Anchors drawn on Anny as anchors of the `body_config` body: pose code, orientation, pelvis and joints."""
    import dataclasses

    import numpy as np

    from scenemotion.body import body_from_config, load_body
    from scenemotion.body.base import posed_body
    from scenemotion.body.smplx_retarget import retarget_to_smplx

    target = body_from_config(body_config)
    retarget = retarget_to_smplx(load_body("anny", body_config.topology, phenotype=body_config.phenotype()), target)
    k, n = anchors.pose.shape[:2]
    pose, orient, transl = retarget(anchors.pose.reshape(k * n, -1), anchors.global_orient.reshape(k * n, 6),
                                    anchors.transl.reshape(k * n, 3))
    joints, _ = posed_body(target, pose, orient, transl)
    return dataclasses.replace(anchors, pose=pose.reshape(k, n, -1), global_orient=orient.reshape(k, n, 6),
                               transl=transl.reshape(k, n, 3), joints=np.asarray(joints).reshape(k, n, -1, 3),
                               meta={**anchors.meta, "body_model": target.model_id, "retargeted_from": "anny"})


#: the `--seal-holes` option of the commands that preprocess scenes
SEAL_OPTION = typer.Option(DEFAULT_PREPROCESS.seal_holes_m, "--seal-holes", help="Openings up to this diameter "
                           "(metres) in walls and floors do not join the room to what is behind them (scan holes).")


@app.command()
@_user_errors
def preprocess(
    scenes: List[Path] = typer.Argument(..., help="Scene meshes (PLY/OBJ/GLB/OFF)."),
    up: str = typer.Option("z", "--up", help="Up axis of the input files: z or y."),
    cache: str = cache_option(),
    voxel: float = typer.Option(DEFAULT_PREPROCESS.voxel_m, "--voxel", help="SDF voxel size in metres."),
    seal_holes: float = SEAL_OPTION,
) -> None:
    """Preprocess scenes into the cache: SDF grid, the room's free space, floor and walkability maps, BPS."""
    from scenemotion.geometry.preprocess import STEPS, preprocess_scene

    config = DEFAULT_PREPROCESS.replace(up=_up_axis(up), voxel_m=voxel, seal_holes_m=seal_holes)
    for scene in scenes:
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                      console=err_console, transient=True, disable=not err_console.is_terminal) as progress:
            task = progress.add_task(f"{scene.name}", total=len(STEPS))

            def on_step(step: str) -> None:
                progress.update(task, description=f"{scene.name}: {step}", completed=STEPS.index(step))

            result = preprocess_scene(scene, config, cache_root=cache, on_step=on_step)
        _print_preprocess(scene, result)


def _print_preprocess(scene: Path, result: Any) -> None:
    from scenemotion.geometry.preprocess import STEPS

    floor = result.floor
    status = "[green]cache hit[/]" if result.cache_hit else "[yellow]computed[/]"
    console.print(f"[bold]{scene}[/] — {status}")
    console.print(f"  scene digest   {result.scene_digest}")
    console.print(f"  config digest  {result.config.digest()}")
    console.print(f"  grid shape     {' x '.join(map(str, result.grid_shape))} at {result.config.voxel_m:g} m")
    console.print(f"  floor height   {floor.floor_z:.3f} m")
    console.print(f"  walkable area  {floor.walkable_area_m2:.2f} m²")
    console.print(f"  BPS features   {len(result.bps.cells)} cells x {len(result.bps.basis)} basis points")
    console.print(f"  cache entry    {result.cache_uri}")
    if result.cache_hit:
        console.print("  time per step  (cache hit; times of the original run)")
    table = Table(show_header=True, header_style="bold", box=None, padding=(0, 2))
    table.add_column("step")
    table.add_column("seconds", justify="right")
    for step in STEPS:
        if step in result.timings_s:
            table.add_row(step, f"{result.timings_s[step]:.3f}")
    table.add_row("total", f"{sum(result.timings_s.values()):.3f}")
    console.print(table)


@app.command("make-room")
@_user_errors
def make_room_command(
    kind: str = typer.Option(..., "--kind", help="living, bedroom, office, dining or apartment."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    out: Path = typer.Option(Path("rooms"), "--out", help="Output folder."),
    scan: bool = typer.Option(False, "--scan", help="Also write the room as a scanner would capture it: one-sided "
                              "walls and floor facing the room, furniture without its hidden faces, holes up to "
                              "20 cm, 5 mm vertex noise (<kind>_<seed>_scan.*)."),
    no_ceiling: bool = typer.Option(False, "--no-ceiling", help="With --scan: leave the scan without a ceiling."),
) -> None:
    """Build a furnished room: mesh (PLY), semantics sidecar and furniture JSON (and with --scan its scan)."""
    import warnings

    from scenemotion.datasets.rooms import make_room

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        files = make_room(kind, seed, out)
        if scan:
            from scenemotion.config import DEFAULT_SCAN
            from scenemotion.datasets.scan import scan_room

            scanned = scan_room(files.mesh, out, seed, DEFAULT_SCAN.replace(ceiling=not no_ceiling))
    for w in caught:
        err_console.print(f"[yellow]warning:[/] {w.message}")
    if files.used_primitives:
        err_console.print("[yellow]note:[/] furniture built from primitives (sweethome3d-furniture not found)")
    console.print(f"mesh       {files.mesh}\nsemantics  {files.labels}\nfurniture  {files.furniture}")
    if scan:
        console.print(f"scan       {scanned.mesh}\n           {scanned.labels}")


corpus_app = typer.Typer(add_completion=False, no_args_is_help=True, help="The training corpus.")
app.add_typer(corpus_app, name="corpus")


@corpus_app.command("build")
@_user_errors
def corpus_build(
    rooms: int = typer.Option(DEFAULT_CORPUS.rooms, "--rooms", help="Procedural rooms to build and fill."),
    seed: int = typer.Option(DEFAULT_CORPUS.seed, "--seed", help="Seed of every random choice."),
    out: Path = typer.Option(Path("corpus"), "--out", help="Output folder (replaced)."),
    minutes: float = typer.Option(DEFAULT_CORPUS.minutes_per_room, "--minutes", help="Minutes of motion per room."),
    episode: float = typer.Option(DEFAULT_CORPUS.episode_s, "--episode", help="Seconds per continuous sequence."),
    cache: str = typer.Option(None, "--cache", help="Scene cache root (default: OUT/cache)."),
    settle_transitions: bool = typer.Option(DEFAULT_CORPUS.settle_transitions, "--settle-transitions",
                                            help="Settle squatting and sitting down and getting up onto the "
                                                 "support (feet out of the floor); off for the shipped models."),
) -> None:
    """Build the corpus: rooms, people moving in them (30 fps, labelled), parquet split by room."""
    from scenemotion.datasets.corpus.build import build_corpus

    config = DEFAULT_CORPUS.replace(rooms=rooms, seed=seed, minutes_per_room=minutes, episode_s=episode,
                                    settle_transitions=settle_transitions)
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=err_console, disable=not err_console.is_terminal) as progress:
        task = progress.add_task("rooms", total=rooms)

        def on_progress(room: str, done: int, total: int) -> None:
            progress.update(task, description=f"room {room}", completed=done, total=total)

        report = build_corpus(config, out, cache_root=cache, on_progress=on_progress)
    manifest = report.manifest
    console.print(f"corpus     {out} ({manifest['frames']} frames at {manifest['fps']:g} fps, "
                  f"{manifest['frames'] / manifest['fps'] / 60:.1f} min)")
    for split, counts in manifest["label_counts"].items():
        rooms_of = [r["room_id"] for r in manifest["rooms"] if r["split"] == split]
        console.print(f"{split:<6} rooms {', '.join(rooms_of)}")
        console.print("       " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    console.print("time       " + ", ".join(f"{k} {v:.1f} s" for k, v in report.timings_s.items()))


@app.command("anchors")
@_user_errors
def anchors_command(
    scene: Path = typer.Argument(..., help="Scene mesh (PLY/OBJ/GLB/OFF), optionally with its .labels.json."),
    actions: str = typer.Option("sit,lie,stand", "--actions", help="Comma-separated actions, one anchor each."),
    samples: int = typer.Option(1, "--samples", help="Independent samples K of the whole action sequence."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    out: Path = typer.Option(Path("anchors"), "--out", help="Output folder: anchors.npz, anchors.json, anchors.png."),
    checkpoints: Path = typer.Option(None, "--checkpoints", help="Folder of the anchor model checkpoints "
                                     "(default data/checkpoints)."),
    no_refiner: bool = typer.Option(False, "--no-refiner", help="Skip the Place Refiner (R)."),
    no_optimize: bool = typer.Option(False, "--no-optimize", help="Skip the L-BFGS anchor optimisation."),
    up: str = typer.Option("z", "--up", help="Up axis of the input file: z or y."),
    cache: str = cache_option(),
    body: str = BODY_OPTION,
    body_model_path: Path = BODY_PATH_OPTION,
    gender: str = GENDER_OPTION,
) -> None:
    """Stage 1: sample human-scene interaction anchors for ACTIONS in SCENE (pose CVAE, placement, R, L-BFGS)."""
    import numpy as np

    from scenemotion.anchors import check_actions, load_models, sample_anchors
    from scenemotion.anchors.targets import resolve_targets
    from scenemotion.config import DEFAULT_ANCHORS
    from scenemotion.geometry.preprocess import preprocess_scene
    from scenemotion.render.anchors import plot_anchors

    body_config = _body_config(body, body_model_path, gender)
    config = DEFAULT_ANCHORS.replace(refiner=not no_refiner, optimize=not no_optimize,
                                     **({"checkpoint_dir": str(checkpoints)} if checkpoints else {}))
    models = load_models(config.checkpoint_dir, refiner=config.refiner)
    tokens = check_actions([a for a in actions.split(",") if a.strip()], models.pose.actions)
    pre = preprocess_scene(scene, DEFAULT_PREPROCESS.replace(up=_up_axis(up)), cache_root=cache)
    wanted, targets = resolve_targets(pre, tokens, scene)
    result = sample_anchors(pre, wanted, samples, seed, config, models=models, scene_name=str(scene), targets=targets)
    if body_config.name != "anny":  # drawn and placed on Anny (the networks' body), then retargeted
        result = _retarget_anchors(result, body_config)
    npz, js = result.save(out)
    png = plot_anchors(pre, result.actions, result.joints, result.transl, result.yaw, out / "anchors.png",
                       title=f"{scene.name}: {actions} (seed {seed})")
    for k in range(result.n_samples):
        for i, a in enumerate(result.actions):
            t = result.transl[k, i]
            console.print(f"sample {k}  {a:<6} pelvis ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f})  "
                          f"yaw {np.degrees(result.yaw[k, i]):6.1f}°")
    console.print(f"anchors    {npz}\n           {js}\nplot       {png}")
    console.print(f"time       {result.meta['per_anchor_s']:.2f} s per anchor")


@app.command("plan")
@_user_errors
def plan_command(
    scene: Path = typer.Argument(..., help="Scene mesh (PLY/OBJ/GLB/OFF)."),
    start: str = typer.Option(..., "--from", help="Start point X,Y in metres (world frame)."),
    goal: str = typer.Option(..., "--to", help="Goal point X,Y in metres (world frame)."),
    paths: int = typer.Option(5, "--paths", help="Number of paths K to sample."),
    method: str = typer.Option("neural", "--method", help="neural, standard, random or shared."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    out: Path = typer.Option(Path("paths"), "--out", help="Output folder: paths.npz, paths.json, paths.png."),
    avoid: List[str] = typer.Option([], "--avoid", help="Avoid-region box XMIN,YMIN,XMAX,YMAX (repeatable)."),
    checkpoints: Path = typer.Option(None, "--checkpoints", help="Folder of neural_mapper.pt "
                                     "(default data/checkpoints)."),
    up: str = typer.Option("z", "--up", help="Up axis of the input file: z or y."),
    cache: str = cache_option(),
) -> None:
    """Stage 2: sample K obstacle-free paths from --from to --to in SCENE (A* + Neural Mapper or a baseline)."""
    from scenemotion.config import DEFAULT_PLAN
    from scenemotion.geometry.preprocess import preprocess_scene
    from scenemotion.planning.plan import Planner, save_paths
    from scenemotion.render.paths import plot_paths

    config = DEFAULT_PLAN.replace(**({"checkpoint_dir": str(checkpoints)} if checkpoints else {}))
    s, g = _xy(start, "--from"), _xy(goal, "--to")
    regions = [_floats(a, "--avoid", 4) for a in avoid]
    pre = preprocess_scene(scene, DEFAULT_PREPROCESS.replace(up=_up_axis(up)), cache_root=cache)
    planner = Planner(pre, config, regions)
    result = planner.plan(s, g, paths, seed, method)
    npz, js = save_paths(result, out, {"scene": str(scene), "from": s, "to": g, "method": method, "seed": seed,
                                       "avoid": regions, "config_digest": config.digest(),
                                       "mapper_sha256": planner.mapper_sha256})
    png = plot_paths(pre, [p.xy for p in result], out / "paths.png",
                     title=f"{scene.name}: {method}, {paths} paths (seed {seed})",
                     avoid_mask=planner.avoid_mask)
    for k, p in enumerate(result):
        console.print(f"path {k}  {p.length_m:5.2f} m  {len(p.xy)} samples")
    console.print(f"paths      {npz}\n           {js}\nplot       {png}")


@app.command("populate")
@_user_errors
def populate_command(
    scene: Path = typer.Argument(..., help="Scene mesh (PLY/OBJ/GLB/OFF), optionally with its .labels.json."),
    actions: str = typer.Option("sit,lie,stand", "--actions", help="Comma-separated action sequence, in order; "
                                "an action may name its furniture: sit@armchair, lie@bed, sit@chair_2."),
    samples: int = typer.Option(1, "--samples", help="Independent samples K (people) of the sequence."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    out: str = typer.Option("out", "--out", help="Output folder (see README: Outputs of populate), or an object "
                            "store URI (s3://bucket/prefix, any fsspec URI) the files are published to."),
    cache: str = cache_option(),
    no_optimize: bool = typer.Option(False, "--no-optimize", help="Skip the motion optimisation."),
    export_vertices: bool = typer.Option(False, "--export-vertices", help="Also store body vertices and faces."),
    up: str = typer.Option("z", "--up", help="Up axis of the input file: z or y."),
    checkpoints: Path = typer.Option(None, "--checkpoints", help="Folder of all checkpoints (default data/checkpoints)."),
    plan_method: str = typer.Option("neural", "--plan-method", help="neural, standard, random or shared."),
    completion_method: str = typer.Option("ours", "--completion-method", help="ours, ours_star or linear."),
    no_preview: bool = typer.Option(False, "--no-preview", help="Skip preview.png."),
    no_glb: bool = typer.Option(False, "--no-glb", help="Skip motion.glb."),
    glb_room: str = typer.Option("separate", "--glb-room", help="separate: the room once per scene in "
                                 "OUT/SCENE/room.glb; embed: the room inside every motion.glb."),
    glb_format: str = typer.Option("skinned", "--glb-format", help="skinned (armature) or morph (a shape per frame)."),
    glb_full_body: bool = typer.Option(False, "--glb-full-body", help="Skin the full-resolution body in motion.glb."),
    no_bvh: bool = typer.Option(False, "--no-bvh", help="Skip motion.bvh."),
    seal_holes: float = SEAL_OPTION,
    body: str = BODY_OPTION,
    body_model_path: Path = BODY_PATH_OPTION,
    gender: str = GENDER_OPTION,
) -> None:
    """The whole pipeline: people doing ACTIONS in SCENE — anchors, paths, completed and optimised motion."""
    import time

    from scenemotion.config import DEFAULT_POPULATE
    from scenemotion.pipeline.populate import populate

    config = DEFAULT_POPULATE.replace(
        body=_body_config(body, body_model_path, gender),
        preprocess=DEFAULT_PREPROCESS.replace(up=_up_axis(up), seal_holes_m=seal_holes), plan_method=plan_method,
        completion_method=completion_method, optimize=not no_optimize, export_vertices=export_vertices,
        preview=not no_preview, glb=not no_glb, glb_room=glb_room, glb_format=glb_format, glb_full_body=glb_full_body,
        bvh=not no_bvh)
    if checkpoints:
        config = config.with_checkpoints(str(checkpoints))
    wanted = [a for a in actions.split(",") if a.strip()]
    t0 = time.perf_counter()

    def on_stage(stage: str, k: int) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f} s[/]  sample {k}: {stage}")

    result = populate(scene, wanted, samples, seed, config, out=out, cache_root=cache,
                      on_stage=on_stage)
    root = out.rstrip("/") if "://" in out else str(Path(out))
    for r in result.samples:
        m = r.metrics
        where = f"{root}/{r.folder.relative_to(result.out)}" if r.folder and result.out else r.folder
        console.print(f"sample {r.index}  {m['frames']} frames ({m['duration_s']:.1f} s), path {m['path_length_m']:.2f} m, "
                      f"non-collision {m['non_collision']:.4f}, foot skate {m['foot_skate_mps']:.3f} m/s  → {where}")
    for k, f in sorted(result.failures.items()):
        err_console.print(f"[bold red]sample {k} failed[/] in {f.stage}: {f.error}")
    console.print(f"report     {root}/report.json\nframes     {root}/frames")
    console.print(f"time       {result.report['timings_s']['total']:.1f} s")


@app.command("evaluate")
@_user_errors
def evaluate_command(
    rooms: str = typer.Option("test", "--rooms", help="test (the corpus' test split, rooms unseen in training), "
                              "unseen[:N] (N make-room rooms no training corpus used, default 10, and their scans, "
                              "built into OUT/unseen_rooms) or a folder of scene meshes (no human reference: FD and "
                              "reference rows skipped)."),
    tables: str = typer.Option(None, "--tables", help="Comma-separated tables to measure: anchors, paths, motion, "
                               "plausibility (default all)."),
    corpus: Path = typer.Option(Path("corpus"), "--corpus", help="Corpus folder (see `make corpus`)."),
    samples: int = typer.Option(None, "--samples", help="Samples per condition in every table: anchors per action, "
                                "paths per start/goal pair, motions per anchor pair (default 100 / 50 / 10)."),
    out: Path = typer.Option(Path("eval"), "--out", help="Output folder: results.json, RESULTS.md, plots/, rooms/."),
    quick: bool = typer.Option(False, "--quick", help="Smoke run (CI): a few samples per table; numbers not firm."),
    cache: str = cache_option(),
    checkpoints: Path = typer.Option(None, "--checkpoints", help="Folder of all checkpoints (default data/checkpoints)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    workers: int = typer.Option(0, "--workers", help="Fan the rooms out on a local Dask cluster of N workers "
                                "(the `evaluate` flow, through Prefect); 0 runs them in this process."),
    dask_address: str = typer.Option(None, "--dask-address", help="Fan the rooms out on an existing Dask cluster."),
) -> None:
    """The paper's evaluation (Tables 1-3, the supplement's physical table, semantic correctness, time per stage)."""
    import shlex
    import time

    if workers or dask_address:
        with _orchestration():
            from flows.evaluate import run_evaluate
        state = run_evaluate(workers or None, dask_address, rooms=rooms, corpus=str(corpus), out=str(out),
                             samples=samples, quick=quick, cache=cache, tables=tables,
                             checkpoints=str(checkpoints) if checkpoints else None, seed=seed,
                             on_server=lambda s: console.print(f"Prefect UI {s.ui}"))
        console.print(f"results    {out / 'results.json'}\n           {out / 'RESULTS.md'}\n{state.message}")
        if not state.is_completed():
            raise typer.Exit(1)
        return

    from scenemotion.evaluation import DEFAULT_EVAL, EvalSettings, resolve_rooms, run_evaluation

    settings = (EvalSettings.quick() if quick else DEFAULT_EVAL).replace(seed=seed)
    if samples is not None:
        settings = settings.with_samples(samples)
    if checkpoints:
        settings = settings.with_checkpoints(str(checkpoints))
    if tables:
        settings = settings.replace(tables=tuple(t.strip() for t in tables.split(",") if t.strip()))
    specs = resolve_rooms(rooms, corpus, build_dir=out / "unseen_rooms")
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f} s[/]  {msg}")

    flags = ["--rooms", rooms, "--corpus", str(corpus), "--out", str(out), "--seed", str(seed)] + \
        (["--samples", str(samples)] if samples is not None else []) + (["--quick"] if quick else []) + \
        (["--checkpoints", str(checkpoints)] if checkpoints else []) + (["--tables", tables] if tables else [])
    command = "scenemotion evaluate " + " ".join(shlex.quote(a) for a in flags)
    results = run_evaluation(specs, settings, out, cache_root=cache, command=command,
                             on_progress=say, gait_corpus=corpus)
    console.print(f"results    {out / 'results.json'}\n           {out / 'RESULTS.md'}\nplots      {out / 'plots'}")
    console.print(f"time       {results['total_wall_s']:.1f} s")


@app.command("collection")
@_user_errors
def collection_command(
    scenes: List[str] = typer.Argument(..., help="Scene meshes, folders (PROX, Matterport, corpus layouts), glob "
                                       "patterns or manifest files (.txt / .json); local paths or fsspec URIs."),
    actions: List[str] = typer.Option(["sit,lie,stand"], "--actions", help="A comma-separated action sequence; "
                                      "repeat the flag for several sequences per room."),
    samples: int = typer.Option(1, "--samples", help="Independent samples K (people) per sequence."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice (each room as `populate --seed`)."),
    workers: int = typer.Option(2, "--workers", help="Dask worker processes of the local cluster."),
    dask_address: str = typer.Option(None, "--dask-address", help="Scheduler of an existing Dask cluster "
                                     "(tcp://host:8786) instead of a local one."),
    out: str = typer.Option("out", "--out", help="Output folder (as populate's, one folder per room), or an "
                            "object store URI (s3://bucket/prefix, any fsspec URI) the files are published to."),
    cache: str = cache_option("Scene cache and stage results: a folder or fsspec URI every worker reaches "
                              "(default $SCENEMOTION_CACHE, else ~/.cache/scenemotion)."),
    checkpoints: Path = typer.Option(None, "--checkpoints", help="Folder of all checkpoints (default data/checkpoints)."),
    up: str = typer.Option("z", "--up", help="Up axis of the input files: z or y."),
    no_optimize: bool = typer.Option(False, "--no-optimize", help="Skip the motion optimisation."),
    no_preview: bool = typer.Option(False, "--no-preview", help="Skip preview.png."),
    no_glb: bool = typer.Option(False, "--no-glb", help="Skip motion.glb."),
    keep_server: bool = typer.Option(False, "--keep-server", help="Leave a Prefect server this command started "
                                     "running (its UI stays up; the next run reuses it)."),
    server_host: str = typer.Option("127.0.0.1", "--server-host", help="Host the Prefect server this command "
                                    "starts listens on; beyond loopback (0.0.0.0) it needs "
                                    "PREFECT_SERVER_API_AUTH_STRING=user:password."),
    dask_tls_ca: Path = typer.Option(None, "--dask-tls-ca", help="CA file of a TLS scheduler (tls://…); with "
                                     "--dask-tls-cert/--dask-tls-key (or DASK_DISTRIBUTED__COMM__TLS__*)."),
    dask_tls_cert: Path = typer.Option(None, "--dask-tls-cert", help="This client's TLS certificate (PEM)."),
    dask_tls_key: Path = typer.Option(None, "--dask-tls-key", help="This client's TLS private key (PEM)."),
    seal_holes: float = SEAL_OPTION,
    body: str = BODY_OPTION,
    body_model_path: Path = BODY_PATH_OPTION,
    gender: str = GENDER_OPTION,
) -> None:
    """Populate many rooms on Dask workers, one room per unit of work, cached and resumable (Prefect).

    Exit codes: 0 every room ok; 1 some room failed (see collection.json); 2 bad arguments or an unreachable
    cluster / server (one line, nothing started); 128+N stopped by signal N (SIGTERM 143, SIGINT 130)."""
    with _orchestration():
        from flows.collection import check_collection, run_collection
        from flows.runtime import dask_security, run_stoppable, server_auth
    body_config = _body_config(body, body_model_path, gender)
    overrides = {"optimize": not no_optimize, "preview": not no_preview, "glb": not no_glb,
                 **({"body": {"name": body_config.name, "smplx_model_path": body_config.smplx_model_path,
                              "smplx_gender": body_config.smplx_gender}} if body_config.name != "anny" else {}),
                 **({"preprocess": {"seal_holes_m": seal_holes}} if seal_holes != DEFAULT_PREPROCESS.seal_holes_m
                    else {})}
    ckpt = str(checkpoints) if checkpoints else None
    args = (scenes, actions, samples, seed, out, cache, workers, dask_address, overrides, ckpt, _up_axis(up))
    check_collection(*args)  # argument errors: one line, exit 2, before any server or cluster starts
    if not os.environ.get("PREFECT_API_URL"):
        server_auth(server_host)  # a server it would start beyond loopback needs a login
    security = dask_security(*(str(p) if p else None for p in (dask_tls_ca, dask_tls_cert, dask_tls_key)))
    state, summary = run_stoppable(lambda: run_collection(
        *args, keep_server=keep_server, on_server=lambda s: console.print(f"Prefect UI {s.ui}"),
        security=security, server_host=server_host))
    _print_collection(state, summary, out)
    if not state.is_completed():
        raise typer.Exit(1)


def _print_collection(state: Any, summary: dict[str, Any], out: str) -> None:
    """Stage counts, failed rooms and the files of a collection run (only when this run wrote them)."""
    from scenemotion.ids import STAGES as STAGE_ORDER

    stages = summary.get("stages", {})
    for stage in sorted(stages, key=lambda st: STAGE_ORDER.index(st) if st in STAGE_ORDER else len(STAGE_ORDER)):
        console.print(f"{stage:<13} {stages[stage]['computed']} computed, {stages[stage]['cached']} cached")
    for scene_id, error in summary.get("failures", {}).items():
        err_console.print(f"[bold red]failed:[/] {scene_id}: {error}")
    if summary.get("flow_run_id"):  # this run's summary: it wrote both files
        root = str(out).rstrip("/")
        console.print(f"report     {root}/report.json\nsummary    {root}/collection.json")
    if state.message:
        console.print(state.message)


@app.command("browse")
@_user_errors
def browse_command(
    out: Path = typer.Argument(..., help="Output folder of populate / collection (holds report.json)."),
    serve: bool = typer.Option(False, "--serve", help="Also serve OUT on http://127.0.0.1:PORT until Ctrl-C: the "
                               "3D player needs it (browsers do not let a file:// page read motion.glb)."),
    port: int = typer.Option(8000, "--port", help="Port of --serve (0: any free one)."),
) -> None:
    """Write OUT/index.html: scenes, sequences and samples with previews, status, sortable metrics, 3D player."""
    from scenemotion.browse import make_server, write_browser

    page = write_browser(out)
    console.print(f"page       {page}")
    if serve:
        try:
            server = make_server(out, port)
        except OSError as exc:
            raise ScenemotionError(f"--port {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror}); "
                                   "pick another port") from None
        console.print(f"serving    http://127.0.0.1:{server.server_port}/index.html  (Ctrl-C stops)")
        sys.stdout.flush()  # the URL reaches a pipe (a script waiting for it) before serving blocks
        with server:
            try:
                server.serve_forever()
            except KeyboardInterrupt:
                pass


@contextlib.contextmanager
def _orchestration() -> Iterator[None]:
    """Around importing a flows module: say which extra to install when Prefect / Dask are missing.

    The CLI is the one place in `scenemotion` that imports `flows` (lazily, inside the commands that run
    them); the library itself never imports tasks, flows or Prefect."""
    try:
        yield
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("prefect", "prefect_dask", "dask", "distributed"):
            raise ScenemotionError(f"this command needs Prefect and Dask ({exc.name} is missing); install them "
                                   "with `pip install -c constraints.txt -e '.[orchestration]'` (make setup does)")
        raise


def _floats(value: str, flag: str, n: int) -> list[float]:
    try:
        parts = [float(v) for v in value.split(",")]
    except ValueError:
        parts = []
    if len(parts) != n:
        raise ScenemotionError(f"{flag} {value!r}: give {n} comma-separated numbers")
    return parts


def _xy(value: str, flag: str) -> list[float]:
    return _floats(value, flag, 2)


def _up_axis(value: str) -> UpAxis:
    if value not in ("z", "y"):
        raise ScenemotionError(f"--up {value!r}: use z or y")
    return value  # type: ignore[return-value]


def main(argv: Optional[List[str]] = None) -> None:
    """Console-script entry point."""
    app(args=argv, prog_name="scenemotion", standalone_mode=True)


if __name__ == "__main__":
    main(sys.argv[1:])
