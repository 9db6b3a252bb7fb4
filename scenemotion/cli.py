"""The `scenemotion` command line: thin wrappers over the library, one line per error, exit code 2.

Commands: `preprocess` (scene → cached SDF, maps, BPS) and `make-room` (procedural furnished room).
Later stages add their own commands here.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Any, Callable, List, Optional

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


def default_cache_dir() -> str:
    """`$SCENEMOTION_CACHE`, else `~/.cache/scenemotion`."""
    return os.environ.get("SCENEMOTION_CACHE", str(Path.home() / ".cache" / "scenemotion"))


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


@app.command()
@_user_errors
def preprocess(
    scenes: List[Path] = typer.Argument(..., help="Scene meshes (PLY/OBJ/GLB/OFF)."),
    up: str = typer.Option("z", "--up", help="Up axis of the input files: z or y."),
    cache: str = typer.Option(None, "--cache", help="Cache root: a folder or an fsspec URI. "
                              "Default $SCENEMOTION_CACHE or ~/.cache/scenemotion."),
    voxel: float = typer.Option(DEFAULT_PREPROCESS.voxel_m, "--voxel", help="SDF voxel size in metres."),
) -> None:
    """Preprocess scenes into the cache: SDF grid, floor and walkability maps, BPS features."""
    from scenemotion.geometry.preprocess import STEPS, preprocess_scene

    config = DEFAULT_PREPROCESS.replace(up=_up_axis(up), voxel_m=voxel)
    cache_root = cache or default_cache_dir()
    for scene in scenes:
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                      console=err_console, transient=True, disable=not err_console.is_terminal) as progress:
            task = progress.add_task(f"{scene.name}", total=len(STEPS))

            def on_step(step: str) -> None:
                progress.update(task, description=f"{scene.name}: {step}", completed=STEPS.index(step))

            result = preprocess_scene(scene, config, cache_root=cache_root, on_step=on_step)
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
) -> None:
    """Build a furnished room: mesh (PLY), semantics sidecar and furniture JSON."""
    import warnings

    from scenemotion.datasets.rooms import make_room

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        files = make_room(kind, seed, out)
    for w in caught:
        err_console.print(f"[yellow]warning:[/] {w.message}")
    if files.used_primitives:
        err_console.print("[yellow]note:[/] furniture built from primitives (sweethome3d-furniture not found)")
    console.print(f"mesh       {files.mesh}\nsemantics  {files.labels}\nfurniture  {files.furniture}")


corpus_app = typer.Typer(add_completion=False, no_args_is_help=True, help="The training corpus.")
app.add_typer(corpus_app, name="corpus")


@corpus_app.command("build")
@_user_errors
def corpus_build(
    rooms: int = typer.Option(DEFAULT_CORPUS.rooms, "--rooms", help="Procedural rooms to build and fill."),
    seed: int = typer.Option(DEFAULT_CORPUS.seed, "--seed", help="Seed of every random choice."),
    out: Path = typer.Option(Path("corpus"), "--out", help="Output folder (replaced)."),
    minutes: float = typer.Option(DEFAULT_CORPUS.minutes_per_room, "--minutes", help="Minutes of motion per room."),
    cache: str = typer.Option(None, "--cache", help="Scene cache root (default: OUT/cache)."),
) -> None:
    """Build the corpus: rooms, people moving in them (30 fps, labelled), parquet split by room."""
    from scenemotion.datasets.corpus.build import build_corpus

    config = DEFAULT_CORPUS.replace(rooms=rooms, seed=seed, minutes_per_room=minutes)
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


def _up_axis(value: str) -> UpAxis:
    if value not in ("z", "y"):
        raise ScenemotionError(f"--up {value!r}: use z or y")
    return value  # type: ignore[return-value]


def main(argv: Optional[List[str]] = None) -> None:
    """Console-script entry point."""
    app(args=argv, prog_name="scenemotion", standalone_mode=True)


if __name__ == "__main__":
    main(sys.argv[1:])
