"""Preprocessing speed and SDF sign quality, side by side with the raw libraries, in one run.

For the shipped sample rooms, one ≥150k-face room and one scan-like shell of ~500k faces (one-sided
walls, holes, noise: `scenemotion.datasets.scan`), prints per room: the time of each
preprocessing step, the raw open3d distance + libigl winding-number SDF on the same grid (the
winding number at every voxel), the open3d ray-parity SDF, the sign errors of ours, of the raw
winding number and of ray parity against the exact winding number (libigl `winding_number`, no
approximation) on sampled voxels, the voxels (off surfaces) where our sign and the raw winding
number's differ, and the peak memory of the preprocessing process. Each measurement runs in a fresh process so that peak RSS is that of one job.

    .venv/bin/python benchmarks/preprocess.py [--samples 3000] [--big-faces 150000] [--repeat 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ON_SURFACE_M = 1e-3
sys.path.insert(0, str(REPO))


def build_big_room(out_dir: Path, min_faces: int) -> Path:
    """An apartment with full-resolution furniture, subdivided until it has at least `min_faces` faces."""
    import trimesh

    from scenemotion.config import RoomConfig
    from scenemotion.datasets.rooms import make_room

    files = make_room("apartment", 11, out_dir, RoomConfig(max_faces_per_item=40000))
    mesh = trimesh.load(files.mesh, process=False)
    while len(mesh.faces) < min_faces:
        mesh = mesh.subdivide()
    path = out_dir / f"apartment_{len(mesh.faces) // 1000}k.ply"
    mesh.export(path)
    return path


def build_big_scan(out_dir: Path) -> Path:
    """A scan-like shell of an apartment (make-room seed 11) with the default scan settings: ~500k faces."""
    from scenemotion.datasets.scan import make_scan_room

    files = make_scan_room("apartment", 11, out_dir)
    import trimesh

    faces = len(trimesh.load(files.mesh, process=False).faces)
    path = out_dir / f"apartment_scan_{faces // 1000}k.ply"
    files.mesh.rename(path)
    files.labels.rename(path.with_name(path.stem + ".labels.json"))
    return path


def run_preprocess(path: str, cache: str, queue: mp.Queue) -> None:
    from scenemotion.geometry import preprocess_scene

    result = preprocess_scene(path, cache_root=cache)
    queue.put({"timings": result.timings_s, "grid": result.grid_shape,
               "walkable_m2": result.floor.walkable_area_m2,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def run_baselines(path: str, n_samples: int, queue: mp.Queue) -> None:
    import igl
    import open3d as o3d

    from scenemotion.config import DEFAULT_PREPROCESS as cfg
    from scenemotion.geometry import GridSpec, load_scene
    from scenemotion.geometry.sdf import inside_on_grid, raycasting_scene

    scene = load_scene(path)
    spec = GridSpec.around(scene.bounds, cfg.voxel_m, cfg.pad_m)
    points = spec.points()
    V, F = scene.vertices, scene.faces
    rc = raycasting_scene(V, F)
    t0 = time.perf_counter()
    dist = rc.compute_distance(o3d.core.Tensor(points)).numpy()
    wn = igl.fast_winding_number(V.astype(np.float64), F.astype(np.int64), points.astype(np.float64))
    raw_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    parity = rc.compute_signed_distance(o3d.core.Tensor(points)).numpy()
    parity_s = time.perf_counter() - t0
    fwn_inside = wn > 0.5
    parity_inside = parity < 0
    ours_inside = inside_on_grid(V, F, spec, dist)  # what preprocessing uses

    # reference: the exact generalized winding number on sampled voxels, half of them near surfaces.
    # Voxels lying on a surface (distance < 1 mm: grid samples on axis-aligned walls and floors) are
    # left out: the winding number jumps there and either sign is right for a distance of zero.
    rng = np.random.default_rng(0)
    off_surface = dist >= ON_SURFACE_M
    near = np.flatnonzero(off_surface & (dist < 0.15))
    pick = np.concatenate([rng.choice(np.flatnonzero(off_surface), n_samples // 2, replace=False),
                           rng.choice(near, min(len(near), n_samples // 2), replace=False)])
    exact_inside = igl.winding_number(V.astype(np.float64), F.astype(np.int64), points[pick].astype(np.float64)) > 0.5
    queue.put({"raw_s": raw_s, "parity_s": parity_s, "faces": len(F), "points": len(points),
               "ours_err": int((ours_inside[pick] != exact_inside).sum()),
               "ours_vs_fwn": int(((ours_inside != fwn_inside) & off_surface).sum()),
               "fwn_err": int((fwn_inside[pick] != exact_inside).sum()),
               "parity_err": int((parity_inside[pick] != exact_inside).sum()), "checked": len(pick),
               "disagree_grid": int(((fwn_inside != parity_inside) & off_surface).sum())})


def in_fresh_process(target, *args) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=target, args=(*args, queue))
    proc.start()
    out = queue.get()
    proc.join()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=3000, help="voxels checked against the exact winding number")
    parser.add_argument("--big-faces", type=int, default=150_000, help="face count of the large room")
    parser.add_argument("--skip-big", action="store_true")
    parser.add_argument("--skip-scan", action="store_true", help="leave out the ~500k-face scan-like shell")
    parser.add_argument("--only-scan", action="store_true", help="measure the scan-like shell only")
    parser.add_argument("--repeat", type=int, default=1,
                        help="measure each room this many times, alternating ours and the baselines; keep the fastest")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        rooms = [] if args.only_scan else sorted((REPO / "data" / "scenes").glob("*.ply"))
        if not args.skip_big and not args.only_scan:
            rooms.append(build_big_room(tmp_path, args.big_faces))
        if not args.skip_scan:
            rooms.append(build_big_scan(tmp_path))
        rows = []
        for room in rooms:
            runs = []
            for k in range(args.repeat):  # alternate, so that a noisy neighbour hurts both sides alike
                ours = in_fresh_process(run_preprocess, str(room), str(tmp_path / f"cache{k}"))
                base = in_fresh_process(run_baselines, str(room), args.samples)
                runs.append((ours, base))
            ours = min((r[0] for r in runs), key=lambda o: sum(o["timings"].values()))
            base = min((r[1] for r in runs), key=lambda b: b["raw_s"])
            rows.append((room.stem, ours, base))
            print(f"measured {room.stem}", file=sys.stderr)

    steps = ("load", "distance", "sign", "floor", "room", "bps", "write")
    header = ["room", "faces", "grid points", *steps, "total", "raw o3d+igl SDF", "total / raw",
              "parity SDF", "sign errors ours / fwn / parity (of N)", "ours≠fwn voxels", "fwn≠parity voxels", "peak RSS MB"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for name, ours, base in rows:
        t = ours["timings"]
        total = sum(t.values())
        cells = [name, f"{base['faces']:,}", f"{base['points']:,}", *(f"{t.get(s, 0):.2f}" for s in steps),
                 f"{total:.2f}", f"{base['raw_s']:.2f}", f"{total / base['raw_s']:.2f}", f"{base['parity_s']:.2f}",
                 f"{base['ours_err']} / {base['fwn_err']} / {base['parity_err']} ({base['checked']})",
                 f"{base['ours_vs_fwn']:,}", f"{base['disagree_grid']:,}",
                 f"{ours['peak_rss_mb']:.0f}"]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
