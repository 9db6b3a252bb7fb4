"""Throughput of `populate` end to end (frames per second on one core) and the quality it buys, for this tree
and for a baseline git ref side by side, in one run.

    python benchmarks/populate.py [--baseline eaee205] [--unseen 3] [--scans 1] [--samples 2] [--repeat 3]
                                  [--threads 1] [--corpus DIR] [--keep DIR] [--config JSON]

Rooms: the three sample rooms (data/scenes), `--unseen` make-room rooms the training corpus never used
(seeds 100…) and the scan-like shells of the first `--scans` of them (one-sided, holed, noisy: `make-room --scan`); actions sit,lie,stand (lie left out where a room has neither bed nor sofa), `--samples`
samples per room, default outputs (preview, GLB, BVH), preprocessing cached (an untimed warm-up per room).
Each code runs in its own process (the baseline from a `git worktree` of `--baseline`; its checkpoints are
those of that ref), one torch thread, models loaded once; a run is one room × one seed, timed whole;
frames/s = frames / seconds over all rooms of a repeat, median over `--repeat` seeds.

Quality is measured by this tree's code on the motion.npz files both codes wrote, so the two columns use one
ruler: non-collision, frames ≥ 5 cm deep, floating frames (no vertex within 3 cm), contact within 2 cm,
mid-stance ankle speed, largest vertex move per frame, APD (the samples of a run, joints resampled to 60
frames) and, with `--corpus` (a `scenemotion corpus build` folder), FD of the frame features against its
frames (Table 3's features). Small numeric differences in the anchors (a faster lookup) change which motions
the two codes make, so the same measures are also taken on identical inputs: both codes' `optimize_sequence`
on the completed motions of seed 0 that this tree makes with the optimisation off.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("anchors", "planning", "completion", "optimisation", "body", "metrics")
KINDS = ("bedroom", "living", "apartment", "office", "dining")


# ---- the worker: one code's runs, in its own process ------------------------------------------------------

def worker(args: argparse.Namespace) -> None:
    """Run every room × repeat with the code importable from `args.tree`; write timings to `args.result`."""
    sys.path.insert(0, str(Path(args.tree).resolve()))
    sys.path.insert(1, str(ROOT / "benchmarks"))
    import torch
    from measure import peak_rss_mb

    import scenemotion
    from scenemotion.config import DEFAULT_POPULATE, with_overrides
    from scenemotion.pipeline import load_pipeline_models, populate

    config = with_overrides(DEFAULT_POPULATE, json.loads(args.config_json or "{}"))
    print(f"code: {Path(scenemotion.__file__).parent}", file=sys.stderr)
    torch.set_num_threads(args.threads)
    rooms = json.loads(Path(args.rooms_json).read_text())
    models = load_pipeline_models(config)
    out = Path(args.out)
    runs = []
    for room in rooms:  # warm-up: preprocessing into the cache, first calls
        populate(room["mesh"], room["actions"], 1, 1000, config, out=out / "warmup",
                 cache_root=args.cache, models=models)
    for r in range(args.repeat):
        for room in rooms:
            t = time.perf_counter()
            res = populate(room["mesh"], room["actions"], args.samples, r, config, out=out / f"run{r}",
                           cache_root=args.cache, models=models)
            seconds = time.perf_counter() - t
            stages = {s: sum(x.timings_s.get(s, 0.0) for x in res.samples) for s in STAGES}
            stages["export"] = res.report["timings_s"].get("export", 0.0)
            runs.append({"repeat": r, "room": room["name"], "seconds": seconds, "stages": stages,
                         "frames": sum(int(x.metrics["frames"]) for x in res.samples),
                         "failed": len(res.failures), "folder": str(out / f"run{r}" / Path(room["mesh"]).stem)})
    Path(args.result).write_text(json.dumps({"runs": runs, "peak_rss_gb": peak_rss_mb() / 1024}))


def optimise_worker(args: argparse.Namespace) -> None:
    """Run this code's `optimize_sequence` on the completed motions listed in `args.inputs_json` (identical
    inputs for both codes); write each result beside and the seconds to `args.result`."""
    sys.path.insert(0, str(Path(args.tree).resolve()))
    import numpy as np
    import torch

    from scenemotion.config import DEFAULT_POPULATE
    from scenemotion.geometry.preprocess import preprocess_scene
    from scenemotion.geometry.sdf_torch import TorchSDF
    from scenemotion.optimize.motion import optimize_sequence
    from scenemotion.pipeline import load_pipeline_models

    torch.set_num_threads(args.threads)
    models = load_pipeline_models(DEFAULT_POPULATE)
    body = models.body
    # the baseline's code may predate held pose features
    held = {"held_pose": models.held_pose(DEFAULT_POPULATE.completion_method)} if hasattr(models, "held_pose") else {}
    out, seconds = Path(args.out), []
    out.mkdir(parents=True, exist_ok=True)
    for i, item in enumerate(json.loads(Path(args.inputs_json).read_text())):
        pre = preprocess_scene(item["mesh"], DEFAULT_POPULATE.preprocess, cache_root=args.cache)
        z = np.load(item["npz"])
        t = time.perf_counter()
        f = optimize_sequence(body, TorchSDF(pre.sdf), pre.floor, z["pose"], z["global_orient"], z["transl"],
                              z["anchor_frames"], float(z["fps"]), DEFAULT_POPULATE.optim, **held)
        seconds.append(time.perf_counter() - t)
        labels, times = z["frame_actions"], getattr(f, "times", None)  # a retimed motion: the labels at its frames
        if times is not None:
            labels = labels[np.clip(np.rint(times).astype(np.int64), 0, len(labels) - 1)]
        np.savez(out / f"{i:03d}.npz", pose=f.pose, global_orient=f.global_orient, transl=f.transl,
                 frame_actions=labels)
    Path(args.result).write_text(json.dumps({"seconds": seconds}))


# ---- the parent: rooms, the two codes, quality on one ruler -----------------------------------------------

def make_rooms(n_unseen: int, folder: Path, n_scans: int = 0) -> list[dict]:
    sys.path.insert(0, str(ROOT))
    from scenemotion.datasets.rooms import make_room
    from scenemotion.datasets.scan import scan_room
    from scenemotion.io.layout import load_furniture

    rooms = [{"name": p.stem, "mesh": str(p), "actions": ["sit", "lie", "stand"]}
             for p in sorted((ROOT / "data" / "scenes").glob("*.ply"))]
    for i in range(n_unseen):
        kind, seed = KINDS[i % len(KINDS)], 100 + i
        files = make_room(kind, seed, folder)
        labels = {item.label for item in load_furniture(files.furniture).items}
        actions = [a for a in ("sit", "lie", "stand") if a != "lie" or labels & {"bed", "sofa"}]
        rooms.append({"name": f"{kind}_{seed}", "mesh": str(files.mesh), "actions": actions})
        if i < n_scans:  # the same room as a scan: one-sided, holed, noisy (`make-room --scan`)
            scan = scan_room(files.mesh, folder, seed)
            rooms.append({"name": Path(scan.mesh).stem, "mesh": str(scan.mesh), "actions": actions})
    return rooms


def baseline_tree(ref: str, folder: Path) -> Path:
    """A detached worktree of `ref` (removed by the caller's temporary folder; pruned from git afterwards)."""
    tree = folder / f"baseline-{ref}"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--force", str(tree), ref], check=True,
                   capture_output=True)
    return tree


def run_code(label: str, tree: Path, args: argparse.Namespace, rooms_json: Path, work: Path) -> dict:
    result = work / f"{label}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--tree", str(tree), "--rooms-json",
           str(rooms_json), "--out", str(work / label), "--result", str(result), "--cache", str(work / "cache"),
           "--samples", str(args.samples), "--repeat", str(args.repeat), "--threads", str(args.threads)]
    if label == "current" and args.config:
        cmd += ["--config-json", args.config]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "PYTHONPATH": str(tree)}
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=str(tree))
    print(f"{label}: {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return json.loads(result.read_text())


def run_groups(runs: list[dict]) -> list[tuple[str, list[Path]]]:
    """(room, the motion.npz of each sample) of every run, as the populate runs wrote them."""
    return [(run["room"], sorted(Path(run["folder"]).glob(f"*_seed{run['repeat']}/sample_*/motion.npz")))
            for run in runs]


def quality(groups: list[tuple[str, list[Path]]], rooms: list[dict], corpus: str | None) -> dict[str, float]:
    """The quality measures of the motions of every group (the samples of one run: APD is within a group),
    measured by this tree's code; joints are posed from each file's pose, orientation and translation."""
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from scenemotion.body.base import posed_body
    from scenemotion.config import DEFAULT_POPULATE
    from scenemotion.evaluation.motion_table import corpus_gaussian, frame_features, resample_frames
    from scenemotion.evaluation.stats import RunningGaussian, fd_between
    from scenemotion.geometry.preprocess import preprocess_scene
    from scenemotion.metrics import apd
    from scenemotion.metrics.gait import leg_length_m, motion_gait_stats, steady_walking, summarize_gait
    from scenemotion.pipeline import load_pipeline_models

    body = load_pipeline_models(DEFAULT_POPULATE).body
    names, rest = body.joint_names, body.rest_joints.numpy()
    scenes = {r["name"]: preprocess_scene(r["mesh"], DEFAULT_POPULATE.preprocess, cache_root=str(ROOT / ".cache"))
              for r in rooms}
    sums = {k: 0.0 for k in ("nc", "deep", "floating", "contact")}
    frames, moves, skates, apds, gauss = 0, [], [], [], RunningGaussian()
    for room, files in groups:
        pre = scenes[room]
        floor_z = float(pre.floor.floor_z)
        joints_of_run = []
        for npz in files:
            m = np.load(npz)
            joints, v = posed_body(body, m["pose"], m["global_orient"], m["transl"])
            d = pre.sdf.query(v.reshape(-1, 3)).reshape(v.shape[:2])
            n = len(v)
            frames += n
            sums["nc"] += float((d >= 0).mean()) * n
            sums["deep"] += float((d <= -0.05).any(1).sum())
            sums["floating"] += float((np.abs(d).min(1) > 0.03).sum())
            sums["contact"] += float((d < 0.02).any(1).sum())
            moves.append(float(np.linalg.norm(np.diff(v, axis=0), axis=-1).max()))
            labels = steady_walking(joints, m["frame_actions"], names, 30.0, floor_z, float(rest[0, 2]))
            gait = summarize_gait(motion_gait_stats(joints, labels, names, 30.0, floor_z, leg_length_m(names, rest)))
            if np.isfinite(gait["mid_stance_speed_mps"]):
                skates.append(float(gait["mid_stance_speed_mps"]))
            joints_of_run.append(resample_frames(joints, 60))
            gauss.add(frame_features(m["pose"], m["global_orient"], m["transl"], floor_z, 30.0))
        if len(joints_of_run) >= 2:
            apds.append(apd(np.stack(joints_of_run).reshape(len(joints_of_run), 60, -1)))
    out = {"frames": frames, "non_collision": sums["nc"] / frames, "deep": sums["deep"] / frames,
           "floating": sums["floating"] / frames, "contact_2cm": sums["contact"] / frames,
           "mid_stance_mps": float(np.median(skates)) if skates else float("nan"),
           "max_move_m": max(moves), "median_max_move_m": float(np.median(moves)),
           "apd": float(np.mean(apds)) if apds else float("nan")}
    if corpus:
        from scenemotion.io.corpus import load_corpus

        out["fd"] = fd_between(gauss, corpus_gaussian(load_corpus(corpus), {}, 30.0))
    return out


def completed_inputs(rooms: list[dict], samples: int, folder: Path) -> list[dict]:
    """Completed motions (populate without optimisation, seed 0, this tree) of every room: the identical inputs
    on which both codes' optimisation is compared."""
    sys.path.insert(0, str(ROOT))
    from scenemotion.config import DEFAULT_POPULATE
    from scenemotion.pipeline import load_pipeline_models, populate

    config = DEFAULT_POPULATE.replace(optimize=False, preview=False, glb=False, bvh=False)
    models = load_pipeline_models(config)
    items = []
    for room in rooms:
        populate(room["mesh"], room["actions"], samples, 0, config, out=folder, cache_root=str(ROOT / ".cache"),
                 models=models)
        for npz in sorted((folder / Path(room["mesh"]).stem).glob("*_seed0/sample_*/motion.npz")):
            items.append({"room": room["name"], "mesh": room["mesh"], "npz": str(npz)})
    return items


def optimise_code(label: str, tree: Path, args: argparse.Namespace, inputs_json: Path, work: Path) -> tuple[list, float]:
    result = work / f"opt-{label}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--optimise-worker", "--tree", str(tree), "--inputs-json",
           str(inputs_json), "--out", str(work / f"opt-{label}"), "--result", str(result), "--cache",
           str(work / "cache"), "--threads", str(args.threads)]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "PYTHONPATH": str(tree)}
    subprocess.run(cmd, check=True, env=env, cwd=str(tree))
    seconds = sum(json.loads(result.read_text())["seconds"])
    return sorted((work / f"opt-{label}").glob("*.npz")), seconds


def summary(result: dict) -> dict:
    runs = result["runs"]
    repeats = sorted({r["repeat"] for r in runs})
    fps = [sum(r["frames"] for r in runs if r["repeat"] == k) / sum(r["seconds"] for r in runs if r["repeat"] == k)
           for k in repeats]
    total = sum(r["seconds"] for r in runs)
    stages = {s: sum(r["stages"].get(s, 0.0) for r in runs) for s in (*STAGES, "export")}
    return {"fps": statistics.median(fps), "fps_range": (min(fps), max(fps)), "seconds": total,
            "frames": sum(r["frames"] for r in runs), "stages": stages, "failed": sum(r["failed"] for r in runs),
            "peak_rss_gb": result["peak_rss_gb"]}


def quality_rows(row, quals: dict[str, dict], labels: list[str], unit: str, corpus: str | None) -> None:
    """The quality measures of `quality()` for each code in `labels`, one table row each (`row` prints one)."""
    row("non-collision %", [100 * quals[k]["non_collision"] for k in labels], "{:.2f}")
    row("frames ≥ 5 cm deep %", [100 * quals[k]["deep"] for k in labels], "{:.2f}")
    row("floating frames %", [100 * quals[k]["floating"] for k in labels], "{:.2f}")
    row("contact within 2 cm %", [100 * quals[k]["contact_2cm"] for k in labels], "{:.2f}")
    row("mid-stance ankle speed m/s (median)", [quals[k]["mid_stance_mps"] for k in labels], "{:.3f}")
    row(f"largest vertex move m (max over {unit})", [quals[k]["max_move_m"] for k in labels], "{:.3f}")
    row(f"... median over {unit}", [quals[k]["median_max_move_m"] for k in labels], "{:.3f}")
    row("APD", [quals[k]["apd"] for k in labels], "{:.2f}")
    if corpus:
        row("FD vs the corpus", [quals[k]["fd"] for k in labels], "{:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="eaee205", help="git ref of the code to compare with ('' to skip)")
    ap.add_argument("--unseen", type=int, default=3, help="make-room rooms never used in training (seeds 100…)")
    ap.add_argument("--scans", type=int, default=1, help="... of which this many also as scan-like shells")
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--corpus", default=None, help="a corpus folder: FD of the frames against its frames")
    ap.add_argument("--keep", default=None, help="keep every output here (default: a temporary folder)")
    ap.add_argument("--config", default=None, help='settings of this tree\'s run as JSON, e.g. \'{"optim": {"iterations": 80}}\'')
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--optimise-worker", action="store_true", help=argparse.SUPPRESS)
    for hidden in ("--tree", "--rooms-json", "--inputs-json", "--out", "--result", "--cache", "--config-json"):
        ap.add_argument(hidden, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    if args.optimise_worker:
        return optimise_worker(args)

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="populate_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    rooms = make_rooms(args.unseen, work / "rooms", args.scans)
    rooms_json = work / "rooms.json"
    rooms_json.write_text(json.dumps(rooms))
    codes, same_inputs = {}, {}
    inputs = completed_inputs(rooms, args.samples, work / "completed")
    inputs_json = work / "inputs.json"
    inputs_json.write_text(json.dumps(inputs))
    trees = {"this tree": ("current", ROOT)}
    try:
        if args.baseline:
            trees = {f"baseline {args.baseline}": ("baseline", baseline_tree(args.baseline, work)), **trees}
        for name, (label, tree) in trees.items():
            codes[name] = run_code(label, tree, args, rooms_json, work)
            same_inputs[name] = optimise_code(label, tree, args, inputs_json, work)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], check=False)
    sums = {k: summary(v) for k, v in codes.items()}
    quals = {k: quality(run_groups(v["runs"]), rooms, args.corpus) for k, v in codes.items()}
    groups_of = lambda files: [(room, [f for f, item in zip(files, inputs) if item["room"] == room])  # noqa: E731
                               for room in dict.fromkeys(item["room"] for item in inputs)]
    same = {k: quality(groups_of(files), rooms, args.corpus) for k, (files, _) in same_inputs.items()}
    labels = list(codes)

    def header() -> None:
        print("| measure | " + " | ".join(labels) + (" | ratio |" if len(labels) == 2 else " |"))
        print("|---|" + "---|" * (len(labels) + (1 if len(labels) == 2 else 0)))

    print(f"populate of {len(rooms)} rooms ({', '.join(r['name'] for r in rooms)}) × {args.repeat} seeds × "
          f"{args.samples} samples, default outputs, {args.threads} torch thread(s), preprocessing cached")
    print()
    header()

    def row(name: str, values: list[float], fmt: str, ratio: bool = False) -> None:
        cells = [fmt.format(v) if v is not None else "–" for v in values]
        extra = f" {values[1] / values[0]:.2f}× |" if ratio and len(values) == 2 and values[0] else (" |" if len(values) == 2 else "")
        print(f"| {name} | " + " | ".join(cells) + " |" + extra)

    row("frames / s, end to end (median of seeds)", [sums[k]["fps"] for k in labels], "{:.1f}", True)
    row("frames", [sums[k]["frames"] for k in labels], "{:d}")
    row("failed samples", [sums[k]["failed"] for k in labels], "{:d}")
    for s in (*STAGES, "export"):
        row(f"{s} s (all runs)", [sums[k]["stages"][s] for k in labels], "{:.1f}", True)
    row("wall s (all runs)", [sums[k]["seconds"] for k in labels], "{:.1f}", True)
    row("peak RSS GB (worker)", [sums[k]["peak_rss_gb"] for k in labels], "{:.2f}")
    quality_rows(row, quals, labels, "samples", args.corpus)
    print()
    print(f"The optimisation alone on identical inputs: the {len(inputs)} completed motions of seed 0 (this tree's "
          f"anchors, paths and completion; {same[labels[0]]['frames']} frames)")
    print()
    header()
    row("optimisation s", [same_inputs[k][1] for k in labels], "{:.1f}", True)
    row("optimisation frames / s", [same[k]["frames"] / same_inputs[k][1] for k in labels], "{:.1f}", True)
    quality_rows(row, same, labels, "sequences", args.corpus)
    print(f"\noutputs in {work}")


if __name__ == "__main__":
    main()
