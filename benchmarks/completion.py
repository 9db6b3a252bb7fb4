"""Stage-3 motion completion on the corpus's test rooms (unseen in training): the paper's Table 3 (FD, APD,
without / with the motion optimisation) and the supplement's physical-plausibility table.

    python benchmarks/completion.py --corpus CORPUS_DIR [--cache DIR] [--pairs 100] [--motions 10]
        [--opt-pairs 10] [--apd-frames 60] [--seed 0] [--threads 1] [--quick]

Anchor pairs: pair candidate j lives in test room j mod (number of test rooms); its 2-action sequence
is drawn (seed derive_seed("actions", seed, j)) from the ordered pairs of distinct actions among
sit / stand / lie / squat that the room affords (a support surface exists, `SceneContext.support_mask`);
its anchors come from `run_anchors` (seed derive_seed("anchors", seed, j)). Per pair `--motions` K
motions: motion k plans one Neural Mapper path (seed derive_seed("planning", seed, j, k)) and is
completed with seed derive_seed("completion", seed, j, k) by every method — "ours" (Path Refiner +
Motion Synthesizer), "ours_star" (no Path Refiner), "linear" (planned path as trajectory, poses
interpolated linearly between anchors) — so the anchors, the paths and the intermediate walk anchors are
the same for all three and differences come from completion only. A candidate whose anchors or any of
whose K paths raise NoPlacementError / UnreachableError is skipped (counted) and the next one drawn.

APD: per pair, the K motions' world joint positions (T, J, 3) are resampled to `--apd-frames` frames by
linear interpolation in normalised time (motions of one pair differ in length: different paths give
different piece counts), flattened, and `metrics.apd` taken (mean pairwise Euclidean distance, no
division); the mean over pairs. The value grows as sqrt(frames × joints), so the RMS joint distance
APD / sqrt(frames · J) (metres) is printed beside it.

FD: Fréchet distance (`metrics.frechet_distance`, squared, as SAMP) between Gaussian fits of per-frame
features of all synthesized frames (interaction holds included) and of all corpus test frames. Features
that do not depend on where the room is: pose code (D), heading-free root orientation 6D
(`split_heading`), pelvis height above the room's floor (m), pelvis horizontal speed (m/s, central
differences within a motion / a contiguous corpus run); unscaled, 222 + 6 + 2 = 230 dims for Anny
low-res. Gaussians are fitted from running sums (mean, unbiased covariance). Reference: FD of the
corpus train frames against the test frames.

Physical (pooled over frames): non-collision (fraction of body vertices with scene SDF ≥ 0), contact
(PSI/PLACE: any vertex SDF < 0), contact 2 cm (any |SDF| < 2 cm), penetration mean (mean over vertices
and frames of max(−SDF, 0), m); foot skate (`optimize.foot_skate_m`, m/s, stance detected on the motion
before optimisation, the same feet after) averaged over motions. Reference row: corpus test frames in
their rooms (foot skate over contiguous runs, stance detected on each run).

Optimisation (`run_optimisation`, default MotionOptimConfig: 100 Adam iterations) runs only on the first
`--opt-pairs` pairs × K motions; the w/o and w/ columns are both over that subset, and w/o over all pairs
is printed as well. Every cell says how many motions (frames) it is over. Same arguments → same numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.anchors.actions import SUPPORT  # noqa: E402
from scenemotion.anchors.placement import SceneContext  # noqa: E402
from scenemotion.anchors.sample import Anchors, split_heading  # noqa: E402
from scenemotion.body.base import BodyModel  # noqa: E402
from scenemotion.completion.context import SceneSurface  # noqa: E402
from scenemotion.completion.inference import COMPLETION_METHODS  # noqa: E402
from scenemotion.config import DEFAULT_POPULATE, PopulateConfig  # noqa: E402
from scenemotion.datasets.corpus.store import load_corpus, read_manifest  # noqa: E402
from scenemotion.errors import NoPlacementError, UnreachableError  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.geometry.preprocessed import PreprocessedScene  # noqa: E402
from scenemotion.geometry.sdf_torch import TorchSDF  # noqa: E402
from scenemotion.metrics import apd, contact_per_frame, frechet_distance, non_collision_per_frame  # noqa: E402
from scenemotion.optimize import GridSampleSDF, detect_stance, foot_skate_m  # noqa: E402
from scenemotion.pipeline.models import PipelineModels, load_pipeline_models  # noqa: E402
from scenemotion.pipeline.stages import derive_seed, posed_body, run_anchors, run_completion, run_optimisation, \
    run_planning  # noqa: E402
from scenemotion.planning.plan import PlannedPath, Planner  # noqa: E402

ACTIONS = ("sit", "stand", "lie", "squat")
LABELS = {"ours": "Ours", "ours_star": "Ours* (no Path Refiner)", "linear": "Linear interpolation (baseline)"}
CONTACT_2CM = 0.02
#: the paper's PROX numbers (Table 3; supplement "naturalness" table), a different dataset and body model
PAPER_PROX = {  # method: (FD w/o, FD w/, APD w/o, APD w/, non-collision w/o, w/, contact w/o, w/)
    "SA-CSGN": (176.20, 175.28, 2.13, 2.15, 92.37, 98.21, 97.16, 98.72),
    "Wang et al.": (121.22, 120.01, 0.00, 0.00, 93.88, 98.72, 98.31, 99.35),
    "SAMP": (115.34, 114.22, 2.56, 2.57, 94.92, 99.31, 98.18, 99.32),
    "Ours*": (126.46, 124.52, 2.46, 2.46, 94.52, 99.28, 98.22, 99.27),
    "Ours": (112.74, 111.65, 2.77, 2.78, 95.93, 99.61, 98.33, 99.35),
}


# --- per-frame features and running statistics -----------------------------------------------------

def horizontal_speed(transl: np.ndarray, fps: float) -> np.ndarray:
    """Pelvis horizontal speed (T,) m/s of one contiguous motion `transl (T, 3)` (central differences)."""
    if len(transl) < 2:
        return np.zeros(len(transl))
    return np.linalg.norm(np.gradient(np.asarray(transl, np.float64)[:, :2], axis=0), axis=1) * fps


def frame_features(pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray, floor_z: float,
                   fps: float) -> np.ndarray:
    """Room-independent per-frame features (T, D + 8): pose code (T, D), heading-free root orientation 6D
    (T, 6), pelvis height above the floor (T, 1) m, pelvis horizontal speed (T, 1) m/s. One contiguous motion."""
    _, canonical = split_heading(torch.as_tensor(np.asarray(global_orient), dtype=torch.float32))
    t = np.asarray(transl, np.float64)
    return np.concatenate([np.asarray(pose, np.float64), canonical.numpy().astype(np.float64),
                           (t[:, 2] - floor_z)[:, None], horizontal_speed(t, fps)[:, None]], axis=1)


class Gaussian:
    """Running sums of feature rows (N, F) → mean (F,) and unbiased covariance (F, F), without keeping rows."""

    def __init__(self) -> None:
        self.n, self.s1, self.s2 = 0, None, None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        if self.s1 is None:
            self.s1, self.s2 = np.zeros(x.shape[1]), np.zeros((x.shape[1], x.shape[1]))
        self.n += len(x)
        self.s1 += x.sum(0)
        self.s2 += x.T @ x

    def fit(self) -> tuple[np.ndarray, np.ndarray]:
        mu = self.s1 / self.n
        cov = (self.s2 - self.n * np.outer(mu, mu)) / (self.n - 1)
        return mu, (cov + cov.T) / 2


def fd_between(a: Gaussian, b: Gaussian) -> float:
    return frechet_distance(*a.fit(), *b.fit()) if a.n > 1 and b.n > 1 else float("nan")


def resample_frames(x: np.ndarray, n: int) -> np.ndarray:
    """(T, ...) → (n, ...) by linear interpolation in normalised time [0, 1]."""
    x = np.asarray(x, np.float64)
    flat = x.reshape(len(x), -1)
    src, dst = np.linspace(0.0, 1.0, len(x)), np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, flat[:, c]) for c in range(flat.shape[1])], 1).reshape(n, *x.shape[1:])


@dataclass
class Physical:
    """Pooled physical-plausibility sums of one cell (method × w/o|w/ × subset)."""

    frames: int = 0
    motions: int = 0
    non_collision: float = 0.0
    contact: float = 0.0
    contact_2cm: float = 0.0
    penetration: float = 0.0
    skate: list[float] = field(default_factory=list)

    def add(self, sdf: np.ndarray, skate: float | None) -> None:
        """`sdf (T, V)`: scene SDF at every body vertex of each frame; `skate` m/s of this motion."""
        self.frames += len(sdf)
        self.motions += 1
        self.non_collision += float(non_collision_per_frame(sdf).sum())
        self.contact += float(contact_per_frame(sdf).sum())
        self.contact_2cm += float(contact_per_frame(sdf, CONTACT_2CM).sum())
        self.penetration += float(np.clip(-sdf, 0, None).mean(1).sum())
        if skate is not None:
            self.skate.append(float(skate))

    def values(self) -> dict[str, float]:
        n = max(self.frames, 1)
        return {"non_collision": self.non_collision / n, "contact": self.contact / n,
                "contact_2cm": self.contact_2cm / n, "penetration": self.penetration / n,
                "skate": float(np.mean(self.skate)) if self.skate else float("nan")}


@dataclass
class Cell:
    """What one (method, w/o | w/, subset) cell accumulates: FD Gaussian, per-pair APDs, physical sums."""

    gauss: Gaussian = field(default_factory=Gaussian)
    apd: list[float] = field(default_factory=list)
    apd_rms: list[float] = field(default_factory=list)
    phys: Physical = field(default_factory=Physical)
    motions: int = 0


# --- rooms and pairs ---------------------------------------------------------------------------------

@dataclass
class Room:
    room_id: str
    scene: PreprocessedScene
    planner: Planner
    surface: SceneSurface
    sdf: TorchSDF
    lookup: GridSampleSDF
    actions: tuple[str, ...]  #: afforded actions


def afforded_actions(scene: PreprocessedScene, config: PopulateConfig, name: str) -> tuple[str, ...]:
    ctx = SceneContext(scene, name)
    return tuple(a for a in ACTIONS if ctx.support_mask(SUPPORT[a], config.anchors).any())


def draw_pair(rooms: list[Room], j: int, seed: int, k_motions: int, config: PopulateConfig,
              models: PipelineModels) -> tuple[Room, Anchors, list[list[PlannedPath]]]:
    """Pair candidate j: its room, anchors and the K motions' paths; raises NoPlacementError / UnreachableError."""
    room = rooms[j % len(rooms)]
    combos = [c for c in itertools.permutations(room.actions, 2)]
    rng = np.random.default_rng(derive_seed("actions", seed, j))
    actions = combos[int(rng.integers(len(combos)))]
    anchors = run_anchors(room.scene, actions, derive_seed("anchors", seed, j), config, models, room.room_id)
    paths = [run_planning(room.planner, anchors, derive_seed("planning", seed, j, k), config)
             for k in range(k_motions)]
    return room, anchors, paths


def vertex_sdf(lookup: GridSampleSDF, vertices: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Scene SDF (T, V) at body vertices (T, V, 3)."""
    with torch.no_grad():
        return np.concatenate([lookup(torch.as_tensor(vertices[s:s + chunk])).numpy().astype(np.float64)
                               for s in range(0, len(vertices), chunk)])


class Timer:
    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.s[name] = self.s.get(name, 0.0) + now - t0
        return now


# --- corpus reference ----------------------------------------------------------------------------

def corpus_runs(c: Any) -> list[np.ndarray]:
    """Row indices of each contiguous run (same room and sequence, consecutive frames) of a loaded corpus."""
    key = np.char.add(np.char.add(c.room_id.astype(str), "/"), c.sequence_id.astype(str))
    breaks = np.flatnonzero((key[1:] != key[:-1]) | (np.diff(c.frame) != 1)) + 1
    return [r for r in np.split(np.arange(len(c.frame)), breaks) if len(r)]


def corpus_gaussian(c: Any, floors: dict[str, float], fps: float) -> Gaussian:
    g = Gaussian()
    for r in corpus_runs(c):
        g.add(frame_features(c.pose[r], c.global_orient[r], c.transl[r], floors[str(c.room_id[r[0]])], fps))
    return g


def corpus_physical(c: Any, rooms: dict[str, Room], body: BodyModel, config: PopulateConfig, fps: float) -> Physical:
    phys = Physical()
    for r in corpus_runs(c):
        room = rooms[str(c.room_id[r[0]])]
        pose, orient, transl = (np.ascontiguousarray(a[r]) for a in (c.pose, c.global_orient, c.transl))
        _, verts = posed_body(body, pose, orient, transl)
        skate = foot_skate_m(body, room.scene.floor, pose, orient, transl, fps, config=config.optim) \
            if len(r) > 1 else None
        phys.add(vertex_sdf(room.lookup, verts), skate)
    return phys


# --- printing ------------------------------------------------------------------------------------

def f(x: float, nd: int = 2) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=Path("corpus"))
    ap.add_argument("--cache", default=".cache")
    ap.add_argument("--pairs", type=int, default=100, help="anchor pairs (paper: 100)")
    ap.add_argument("--motions", type=int, default=10, help="motions per pair (paper: 10)")
    ap.add_argument("--opt-pairs", type=int, default=10, help="the first N pairs × K motions are also optimised")
    ap.add_argument("--apd-frames", type=int, default=60, help="frames each motion is resampled to for APD")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--quick", action="store_true", help="smoke run: 6 pairs, 3 motions, 2 optimised pairs")
    args = ap.parse_args()
    if args.quick:
        args.pairs, args.motions, args.opt_pairs = 6, 3, 2
    if args.motions < 2 or args.pairs < 1:
        ap.error("--motions must be >= 2 (APD compares motions of one pair) and --pairs >= 1")
    args.opt_pairs = min(args.opt_pairs, args.pairs)
    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    timer = Timer()
    config = DEFAULT_POPULATE
    methods = list(COMPLETION_METHODS)
    fps = config.completion.fps

    t = time.perf_counter()
    models = load_pipeline_models(config)
    body = models.body
    t = timer.add("load models", t)
    manifest = read_manifest(args.corpus)
    test_ids = [r["room_id"] for r in manifest["rooms"] if r["split"] == "test"]
    train_ids = [r["room_id"] for r in manifest["rooms"] if r["split"] == "train"]
    rooms: dict[str, Room] = {}
    for rid in test_ids:
        pre = preprocess_scene(args.corpus / "rooms" / f"{rid}.ply", config.preprocess, cache_root=args.cache)
        sdf = TorchSDF(pre.sdf)
        rooms[rid] = Room(rid, pre, Planner(pre, config.plan, mapper=models.mapper), SceneSurface(pre), sdf,
                          GridSampleSDF(sdf), afforded_actions(pre, config, rid))
    floors = {rid: float(room.scene.floor.floor_z) for rid, room in rooms.items()}
    for rid in train_ids:  # floor heights of the train rooms, for the FD reference; mocap clips have no room
        mesh = args.corpus / "rooms" / f"{rid}.ply"  # mesh and stand on z = 0
        floors[rid] = float(preprocess_scene(mesh, config.preprocess, cache_root=args.cache).floor.floor_z) \
            if mesh.exists() else 0.0
    room_list = [rooms[r] for r in test_ids if len(rooms[r].actions) >= 2]
    t = timer.add("preprocess (cached)", t)

    # cells[(method, "wo" | "w", "all" | "sub")]
    cells: dict[tuple[str, str, str], Cell] = {(m, o, s): Cell() for m in methods for o in ("wo", "w")
                                               for s in ("all", "sub")}
    skipped: list[str] = []
    pairs_done, j = 0, 0
    action_counts: dict[str, int] = {}
    max_candidates = 3 * args.pairs + 10
    n_joints = len(body.joint_names)
    while pairs_done < args.pairs and j < max_candidates:
        t = time.perf_counter()
        try:
            room, anchors, paths = draw_pair(room_list, j, args.seed, args.motions, config, models)
        except (NoPlacementError, UnreachableError) as exc:
            skipped.append(f"candidate {j}: {type(exc).__name__}: {exc}")
            j += 1
            timer.add("anchors + planning", t)
            continue
        t = timer.add("anchors + planning", t)
        in_subset = pairs_done < args.opt_pairs
        key = f"{room.room_id}:{'-'.join(anchors.actions)}"
        action_counts[key] = action_counts.get(key, 0) + 1
        for m in methods:
            cfg = dataclasses.replace(config, completion_method=m)
            joints_wo, joints_w = [], []
            for k, motion_paths in enumerate(paths):
                t = time.perf_counter()
                done = run_completion(room.scene, anchors, motion_paths, derive_seed("completion", args.seed, j, k),
                                      cfg, models, room.surface if m != "linear" else None)
                t = timer.add(f"completion: {m}", t)
                feats = frame_features(done.pose, done.global_orient, done.transl, floors[room.room_id], fps)
                jw, verts = posed_body(body, done.pose, done.global_orient, done.transl)
                joints_wo.append(resample_frames(jw, args.apd_frames))
                cells[m, "wo", "all"].gauss.add(feats)
                cells[m, "wo", "all"].motions += 1
                t = timer.add("features (posing, FD, APD)", t)
                if not in_subset:
                    continue
                cells[m, "wo", "sub"].gauss.add(feats)
                cells[m, "wo", "sub"].motions += 1
                stance = detect_stance(body, room.scene.floor, done.pose, done.global_orient, done.transl, fps,
                                       config.optim).numpy()
                skate = foot_skate_m(body, room.scene.floor, done.pose, done.global_orient, done.transl, fps,
                                     stance=stance, config=config.optim)
                cells[m, "wo", "sub"].phys.add(vertex_sdf(room.lookup, verts), skate)
                t = timer.add("physical metrics", t)
                final = run_optimisation(room.scene, done, config, models, room.sdf)
                t = timer.add("optimisation", t)
                jo, vo = posed_body(body, final.pose, final.global_orient, final.transl)
                joints_w.append(resample_frames(jo, args.apd_frames))
                cells[m, "w", "sub"].gauss.add(frame_features(final.pose, final.global_orient, final.transl,
                                                              floors[room.room_id], fps))
                cells[m, "w", "sub"].motions += 1
                t = timer.add("features (posing, FD, APD)", t)
                skate_w = foot_skate_m(body, room.scene.floor, final.pose, final.global_orient, final.transl, fps,
                                       stance=stance, config=config.optim)
                cells[m, "w", "sub"].phys.add(vertex_sdf(room.lookup, vo), skate_w)
                t = timer.add("physical metrics", t)
            norm = np.sqrt(args.apd_frames * n_joints)
            groups = [("wo", "all", joints_wo)] + ([("wo", "sub", joints_wo), ("w", "sub", joints_w)]
                                                   if in_subset else [])
            for o, s, js in groups:
                a = apd(np.stack(js).reshape(len(js), args.apd_frames, -1))
                cells[m, o, s].apd.append(a)
                cells[m, o, s].apd_rms.append(a / norm)
        pairs_done += 1
        j += 1
        print(f"[pair {pairs_done}/{args.pairs}] {key} ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr,
              flush=True)

    # corpus reference
    t = time.perf_counter()
    test = load_corpus(args.corpus, "test")
    train = load_corpus(args.corpus, "train")
    g_test = corpus_gaussian(test, floors, fps)
    fd_train = fd_between(corpus_gaussian(train, floors, fps), g_test)
    t = timer.add("corpus reference: FD", t)
    ref_phys = corpus_physical(test, rooms, body, config, fps).values()
    n_runs = len(corpus_runs(test))
    t = timer.add("corpus reference: physical", t)

    fd_of = {key: fd_between(c.gauss, g_test) for key, c in cells.items()}
    timer.add("FD", t)
    total_s = time.perf_counter() - t_start

    # --- print ---
    n_sub = cells[methods[0], "wo", "sub"].motions
    n_all = cells[methods[0], "wo", "all"].motions
    fr_sub = cells[methods[0], "wo", "sub"].gauss.n
    print(f"## Motion completion on the corpus test rooms ({', '.join(test_ids)})\n")
    print(f"Settings: {pairs_done} anchor pairs ({len(skipped)} candidates skipped), {args.motions} motions per pair, "
          f"optimisation on the first {min(args.opt_pairs, pairs_done)} pairs; seed {args.seed}; APD on world joint "
          f"positions resampled to {args.apd_frames} frames × {n_joints} joints; plan_method "
          f"{config.plan_method}; completion: {config.completion.frames} frames per piece, piece "
          f"{config.completion.piece_length_m} m; optimisation {config.optim.iterations} Adam iterations "
          f"(lr {config.optim.lr}); config digest {config.digest()}; {args.threads} torch thread(s)"
          + (" (--quick)" if args.quick else ""))
    print("Checkpoints: " + ", ".join(f"{k} {v[:12]}" for k, v in sorted(models.digests.items())))
    ck = Path(config.completion.checkpoint_dir) / "completion.pt"
    if ck.exists():
        print(f"Completion checkpoint: {ck} (modified {time.strftime('%Y-%m-%d %H:%M', time.localtime(ck.stat().st_mtime))})")
    print("Pairs (room:actions × count): " + ", ".join(f"{k} ×{v}" for k, v in sorted(action_counts.items())))
    for s in skipped:
        print(f"- skipped {s}")
    print(f"\nw/o and w/ OPT: the first {min(args.opt_pairs, pairs_done)} pairs × {args.motions} motions = {n_sub} motions "
          f"({fr_sub} frames) per method; 'all pairs': {pairs_done} pairs × {args.motions} = {n_all} motions "
          f"({cells[methods[0], 'wo', 'all'].gauss.n} frames) per method (w/o OPT only). Corpus test frames: "
          f"{g_test.n} in {n_runs} contiguous runs.\n")

    print("### Table 3 (FD ↓ vs the corpus test frames, squared, 230-d room-independent features; APD ↑, joints)\n")
    print("| method | FD w/o OPT | FD w/ OPT | APD w/o OPT | APD w/ OPT | FD w/o OPT (all pairs) | APD w/o OPT (all pairs) "
          "| APD as RMS joint distance (m) w/o / w/ / all pairs |")
    print("|---|---|---|---|---|---|---|---|")
    for m in methods:
        wo, w, al = cells[m, "wo", "sub"], cells[m, "w", "sub"], cells[m, "wo", "all"]
        print(f"| {LABELS[m]} | {f(fd_of[m, 'wo', 'sub'])} | {f(fd_of[m, 'w', 'sub'])} | {f(np.mean(wo.apd))} | "
              f"{f(np.mean(w.apd))} | {f(fd_of[m, 'wo', 'all'])} | {f(np.mean(al.apd))} | "
              f"{f(np.mean(wo.apd_rms), 3)} / {f(np.mean(w.apd_rms), 3)} / {f(np.mean(al.apd_rms), 3)} |")
    print(f"| corpus train frames (reference) | {f(fd_train)} | – | – | – | – | – | – |")

    print("\n### Physical plausibility (supplement table; over the optimised subset; non-collision and contact in %, "
          "pooled over frames; foot skate m/s, mean over motions; penetration mean m over vertices and frames)\n")
    print("| method | non-collision w/o | w/ | contact w/o | w/ | contact 2 cm w/o | w/ | foot skate w/o | w/ "
          "| penetration mean w/o | w/ | motions (frames) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for m in methods:
        a, b = cells[m, "wo", "sub"].phys.values(), cells[m, "w", "sub"].phys.values()
        print(f"| {LABELS[m]} | {f(100 * a['non_collision'])} | {f(100 * b['non_collision'])} | "
              f"{f(100 * a['contact'])} | {f(100 * b['contact'])} | {f(100 * a['contact_2cm'])} | "
              f"{f(100 * b['contact_2cm'])} | {f(a['skate'], 4)} | {f(b['skate'], 4)} | {f(a['penetration'], 5)} | "
              f"{f(b['penetration'], 5)} | {cells[m, 'wo', 'sub'].phys.motions} ({cells[m, 'wo', 'sub'].phys.frames}) |")
    r = ref_phys
    print(f"| corpus test frames (reference) | {f(100 * r['non_collision'])} | – | {f(100 * r['contact'])} | – | "
          f"{f(100 * r['contact_2cm'])} | – | {f(r['skate'], 4)} | – | {f(r['penetration'], 5)} | – | "
          f"{n_runs} runs ({g_test.n}) |")

    print("\n### The paper's numbers on PROX (different dataset, body model and FD/APD features: not comparable "
          "in absolute terms)\n")
    print("| method (paper, PROX) | FD w/o | FD w/ | APD w/o | APD w/ | non-collision w/o | w/ | contact w/o | w/ |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, v in PAPER_PROX.items():
        print(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v) + " |")

    print("\n### Wall time per part (s)\n")
    print("| part | s |")
    print("|---|---|")
    for name, s in timer.s.items():
        print(f"| {name} | {s:.1f} |")
    print(f"| total | {total_s:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
