"""Body model speed: forward and forward+backward at batch 1 and 64, ours side by side with the peers.

Rows: scenemotion's Anny body (low-res and full topology); the `anny` package's own model on the
same rig and topologies (only when its build cache exists, see `scenemotion.body.build`); and the
SMPL-X adapter on a random file in the SMPL-X layout (real sizes: 10475 vertices, 55 joints),
since no licensed SMPL-X file ships. Times are the median of `--runs` runs after warm-up, CPU,
`torch.set_num_threads(--threads)`.

    .venv/bin/python benchmarks/body.py [--runs 15] [--threads 2] [--no-peers]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from measure import median_ms  # noqa: E402

from scenemotion.body import load_body, pose_code  # noqa: E402
from scenemotion.body.anny_body import RIG, TOPOLOGIES  # noqa: E402
from scenemotion.body.build import repo_anny_cache  # noqa: E402


def ours_case(body, batch: int, backward: bool) -> Callable[[], None]:
    g = torch.Generator().manual_seed(batch)
    pose = pose_code.encode(pose_code.random_rotmat((batch, len(body.bone_names)), generator=g))
    orient = pose_code.rotmat_to_6d(pose_code.random_rotmat((batch,), generator=g))
    transl = torch.randn(batch, 3, generator=g)
    if not backward:
        def run() -> None:
            with torch.no_grad():
                body(pose, orient, transl)
        return run
    leaves = [t.clone().requires_grad_(True) for t in (pose, orient, transl)]

    def run_backward() -> None:
        body(*leaves).vertices.square().sum().backward()
    return run_backward


def anny_case(model, batch: int, backward: bool) -> Callable[[], None]:
    g = torch.Generator().manual_seed(batch)
    n = len(model.bone_labels)
    delta = torch.eye(4, dtype=model.dtype).repeat(batch, n, 1, 1)
    delta[:, :, :3, :3] = pose_code.random_rotmat((batch, n), generator=g, dtype=model.dtype)
    if not backward:
        def run() -> None:
            with torch.no_grad():
                model(delta)
        return run
    leaf = delta.clone().requires_grad_(True)

    def run_backward() -> None:
        model(leaf)["vertices"].square().sum().backward()
    return run_backward


def rows_for(label: str, make: Callable[[int, bool], Callable[[], None]], runs: int) -> list[tuple]:
    row = [label]
    for batch in (1, 64):
        for backward in (False, True):
            row.append(median_ms(make(batch, backward), runs))
    return [tuple(row)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-peers", action="store_true", help="only scenemotion's bodies")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rows: list[tuple] = []
    for topology in ("lowres", "full"):
        t0 = time.perf_counter()
        body = load_body("anny", topology)
        load_s = time.perf_counter() - t0
        label = f"scenemotion anny {topology} (V={body.num_vertices}, load {load_s * 1e3:.0f} ms)"
        rows += rows_for(label, lambda b, bw, body=body: ours_case(body, b, bw), args.runs)

    notes = []
    if not args.no_peers:
        cache = repo_anny_cache()
        if (cache / "v14").exists():
            import anny
            from anny.paths import set_anny_cache_path

            set_anny_cache_path(cache)
            for topology, spec in TOPOLOGIES.items():
                for skinning in ("lbs", "warp_lbs"):
                    model = anny.Anny(rig=RIG, topology=spec, skinning_method=skinning)
                    label = f"anny {anny.__version__} {topology} ({skinning}, float64)"
                    rows += rows_for(label, lambda b, bw, m=model: anny_case(m, b, bw), args.runs)
        else:
            notes.append(f"anny package rows skipped: no build cache in {cache} (run python -m scenemotion.body.build)")
        try:
            import smplx  # noqa: F401

            sys.path.insert(0, str(REPO / "tests"))
            from test_body import fabricate_smplx_npz

            with tempfile.TemporaryDirectory() as tmp:
                body = load_body("smplx", model_path=fabricate_smplx_npz(Path(tmp) / "SMPLX_NEUTRAL.npz"))
                rows += rows_for(f"scenemotion smplx adapter (random file, V={body.num_vertices})",
                                 lambda b, bw, body=body: ours_case(body, b, bw), args.runs)
        except ImportError:
            notes.append("SMPL-X row skipped: pip install smplx")

    width = max(len(r[0]) for r in rows)
    print(f"CPU, {args.threads} threads, median of {args.runs} runs, milliseconds per call")
    print(f"{'body':{width}s} | {'fwd B=1':>9s} | {'f+b B=1':>9s} | {'fwd B=64':>9s} | {'f+b B=64':>9s}")
    print("-" * (width + 48))
    for label, *cells in rows:
        print(f"{label:{width}s} | " + " | ".join(f"{c:9.2f}" for c in cells))
    for note in notes:
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
