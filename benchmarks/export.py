"""Output formats of one sample (issue 17): bytes per frame and export seconds, beside its populate time.

Populates one sample (default: `make demo`'s room and actions, seed 0, with optimisation: what a user
runs) with every writer off, timing the pipeline; then writes that sample in each format, timing each
writer (median of `--runs`): motion.npz, the skinned motion.glb (the default), room.glb (once per
scene, not per sample), motion.bvh, and the morph-target motion.glb (`--glb-format morph`, body only;
its old default embedded the room as well). With `--validate` it also runs the Khronos validator.

    .venv/bin/python benchmarks/export.py [--scene data/scenes/apartment_0.ply] [--actions sit,lie,stand]
                                          [--runs 3] [--validate]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import trimesh  # noqa: E402

from scenemotion.config import DEFAULT_POPULATE  # noqa: E402
from scenemotion.geometry.scene import load_scene  # noqa: E402
from scenemotion.io.npz import write_npz  # noqa: E402
from scenemotion.pipeline import load_pipeline_models, populate  # noqa: E402
from scenemotion.pipeline.outputs import motion_arrays  # noqa: E402
from scenemotion.render.bvh_export import write_bvh  # noqa: E402
from scenemotion.render.glb import write_animated_glb  # noqa: E402
from scenemotion.render.room_glb import room_source, write_room_glb  # noqa: E402
from scenemotion.render.skinned import rig_from_body, write_skinned_glb  # noqa: E402


def timed(write: Callable[[], Path], runs: int) -> tuple[Path, float]:
    """The written file and the median seconds of `runs` writes."""
    seconds, path = [], None
    for _ in range(runs):
        t = time.perf_counter()
        path = write()
        seconds.append(time.perf_counter() - t)
    return path, statistics.median(seconds)


def write_room(path: Path, scene: Path) -> Path:
    """room.glb as `populate` writes it: the scene file read and written (its up-to-date check skipped)."""
    sc = load_scene(scene)
    return write_room_glb(path, trimesh.Trimesh(sc.vertices, sc.faces, process=False),
                          room_source(sc.digest, scene.name, "z"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=REPO / "data" / "scenes" / "apartment_0.ply")
    ap.add_argument("--actions", default="sit,lie,stand")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-optimize", action="store_true", help="populate without the motion optimisation")
    ap.add_argument("--validate", action="store_true", help="run the Khronos glTF validator on each .glb")
    args = ap.parse_args()

    config = DEFAULT_POPULATE.replace(preview=False, glb=False, bvh=False, optimize=not args.no_optimize)
    models = load_pipeline_models(config)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        populate(args.scene, args.actions.split(","), 1, args.seed, config, cache_root=str(work / "cache"),
                 models=models)  # warm: the scene cache and the lazily built parts
        t = time.perf_counter()
        result = populate(args.scene, args.actions.split(","), 1, args.seed, config, cache_root=str(work / "cache"),
                          models=models)
        populate_s = time.perf_counter() - t
        r, body = result.samples[0], models.body
        n, fps, final = r.completed.n_frames, r.completed.fps, r.final
        rig = rig_from_body(body)
        sc = load_scene(args.scene)
        room = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
        rows = [
            ("motion.npz", timed(lambda: write_npz(work / "motion.npz", motion_arrays(r, body, False)), args.runs)),
            ("motion.glb (skinned)", timed(lambda: write_skinned_glb(
                work / "motion.glb", rig_from_body(body), final.pose, final.global_orient, final.transl, fps),
                args.runs)),
            ("room.glb (per scene)", timed(lambda: write_room(work / "room.glb", args.scene), args.runs)),
            ("motion.bvh", timed(lambda: write_bvh(work / "motion.bvh", rig, final.pose, final.global_orient,
                                                   final.transl, fps), args.runs)),
            ("motion.glb (morph, body)", timed(lambda: write_animated_glb(
                work / "morph.glb", None, body.faces.numpy(), r.vertices, fps), args.runs)),
            ("motion.glb (morph + room)", timed(lambda: write_animated_glb(
                work / "morph_room.glb", room, body.faces.numpy(), r.vertices, fps), args.runs)),
        ]
        print(f"{args.scene.name}: {args.actions}, seed {args.seed}: {n} frames at {fps:g} fps; "
              f"populate {populate_s:.1f} s ({'no ' if args.no_optimize else ''}optimisation, writers off)")
        print(f"{'file':<28}{'bytes':>12}{'bytes/frame':>13}{'export s':>10}{'% populate':>12}")
        per_sample = 0.0
        for name, (path, seconds) in rows:
            size = path.stat().st_size
            per_frame = f"{size / n:13.0f}" if "per scene" not in name else f"{'-':>13}"
            print(f"{name:<28}{size:12d}{per_frame}{seconds:10.3f}{100 * seconds / populate_s:11.1f}%")
            if name in ("motion.npz", "motion.glb (skinned)", "motion.bvh"):
                per_sample += seconds
        print(f"{'default per-sample export':<28}{'':>12}{'':>13}{per_sample:10.3f}{100 * per_sample / populate_s:11.1f}%"
              "  (npz + skinned glb + bvh; room.glb once per scene)")
        if args.validate:
            from scenemotion.render.validate import summary, validate_glb, validator_package

            if validator_package() is None:
                print("validator: not installed (make setup)")
            for name, (path, _) in rows:
                if path.suffix == ".glb" and validator_package() is not None:
                    print(f"validator {name}: {summary(validate_glb(path))}")


if __name__ == "__main__":
    main()
