"""The whole chain on scan-like rooms beside their thick originals, measured against the original room.

For each room (make-room seeds the training corpus never used): build it, scan it (`scenemotion.datasets.scan`:
one-sided walls and floor, hidden faces gone, holes up to 20 cm, 5 mm noise), populate both with the same
seed, and measure every sample's final motion against the *thick original's* room field: non-collision,
frames with a vertex outside the room (through a wall or the floor), frames 5 cm or more deep, and the
sit / lie anchors that rest on the right furniture (a seat for sit, a bed or sofa for lie). A room with
neither bed nor sofa leaves `lie` out. Prints one table; a failed sequence is shown, not raised.

    .venv/bin/python benchmarks/scans.py [--rooms bedroom_101,living_102,apartment_103] [--samples 2]
                                         [--actions sit,lie,stand] [--no-ceiling]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenemotion.config import DEFAULT_POPULATE, DEFAULT_SCAN  # noqa: E402
from scenemotion.datasets.scan import make_scan_room  # noqa: E402
from scenemotion.errors import ScenemotionError  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.geometry.preprocessed import PreprocessedScene  # noqa: E402
from scenemotion.io.layout import load_furniture  # noqa: E402
from scenemotion.pipeline import load_pipeline_models, populate  # noqa: E402
from scenemotion.pipeline.quality import frame_measures  # noqa: E402

#: what a sit / lie anchor should rest on (labels of our rooms' semantics sidecars)
RIGHT_SUPPORT = {"sit": {"chair", "sofa", "bed"}, "lie": {"bed", "sofa"}}


def support_label(pre: PreprocessedScene, xy: np.ndarray) -> str:
    """The label of the surface under a floor point: the nearest face of the voxel just below the top surface."""
    ij = np.clip(pre.floor.cell_of(xy), 0, np.array(pre.floor.surface_z.shape) - 1)
    top = pre.floor.surface_z[ij[0], ij[1]]
    z = (top if np.isfinite(top) else pre.floor.floor_z) - 0.02
    k = int(np.clip(np.rint((z - pre.sdf.spec.origin[2]) / pre.sdf.spec.voxel_m), 0, pre.sdf.spec.shape[2] - 1))
    return pre.label_names.get(int(pre.labels[ij[0], ij[1], k]), "?") if pre.labels is not None else "?"


def measure(result, truth: PreprocessedScene) -> dict[str, float]:
    """Quality of one populate result's samples against the ground-truth room."""
    nc, out, deep, right, anchors = [], [], [], 0, 0
    for s in result.samples:
        f = frame_measures(truth, s.vertices)
        nc.append(float(f["non_collision"].mean()))
        out.append(float(f["outside_room"].mean()))
        deep.append(float((f["penetration_m"] >= 0.05).mean()))
        for i, a in enumerate(s.anchors.actions):
            if a in RIGHT_SUPPORT:
                anchors += 1
                right += support_label(truth, s.anchors.contact_xy[0, i]) in RIGHT_SUPPORT[a]
    return {"non_collision": float(np.mean(nc)), "outside": float(np.mean(out)), "deep": float(np.mean(deep)),
            "anchors_right": right, "anchors": anchors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", default="bedroom_101,living_102,apartment_103")
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--actions", default="sit,lie,stand")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-ceiling", action="store_true", help="scans without a ceiling")
    args = ap.parse_args()
    actions = args.actions.split(",")
    models = load_pipeline_models(DEFAULT_POPULATE)
    config = DEFAULT_POPULATE.replace(glb=False, preview=False)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for spec in args.rooms.split(","):
            kind, seed = spec.rsplit("_", 1)
            files = make_scan_room(kind, int(seed), root / "rooms", DEFAULT_SCAN.replace(ceiling=not args.no_ceiling))
            truth = preprocess_scene(files.original_mesh, config.preprocess, cache_root=root / "cache")
            labels = {i.label for i in load_furniture(files.furniture).items}
            wanted = [a for a in actions if a != "lie" or labels & {"bed", "sofa"}]  # nowhere to lie: leave it out
            for name, mesh in (("thick original", files.original_mesh), ("scan", files.mesh)):
                t = time.perf_counter()
                try:
                    res = populate(mesh, wanted, args.samples, args.seed, config, out=root / "out",
                                   cache_root=str(root / "cache"), models=models)
                    m, failed = measure(res, truth), ""
                except ScenemotionError as exc:
                    m, failed = None, f"{type(exc).__name__}: {str(exc)[:60]}"
                rows.append((f"{spec} ({','.join(wanted)})", name, m, failed, time.perf_counter() - t))
                print(f"measured {spec} {name}", file=sys.stderr)
    print(f"populate --actions {args.actions} --samples {args.samples} --seed {args.seed}; scans "
          f"{'without' if args.no_ceiling else 'with'} a ceiling; every number measured against the thick "
          "original room")
    print()
    print("| room | mesh | non-collision | frames outside the room | frames ≥ 5 cm deep | sit/lie anchors on the right "
          "furniture | s |")
    print("|---|---|---|---|---|---|---|")
    for spec, name, m, failed, secs in rows:
        if m is None:
            print(f"| {spec} | {name} | failed: {failed} | | | | {secs:.0f} |")
            continue
        print(f"| {spec} | {name} | {m['non_collision']:.4f} | {100 * m['outside']:.2f} % | {100 * m['deep']:.2f} % | "
              f"{m['anchors_right']} of {m['anchors']} | {secs:.0f} |")


if __name__ == "__main__":
    main()
