"""Stage-1 anchors on the corpus's test rooms (unseen in training): the paper's Table 1, plausibility,
semantic correctness and time per anchor.

    python benchmarks/anchors.py --corpus CORPUS_DIR [--checkpoints data/checkpoints] [--per-action 100]

Variants: Baseline (POSA-like placement, top-k sampling), + S (same-action penalty), + S + R (Place
Refiner), each without / with L-BFGS optimisation. Per (room, action) one sequence of `per-action`
anchors of that action (S acts within it), the same poses and selection seed for every variant.
Diversity: K-means (K = 20, scikit-learn, random_state 0) on (θ, t, φ) and on (t, φ), φ as (cos, sin):
entropy of cluster sizes (natural log) and mean distance to the assigned centre, averaged over
(room, action).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from shapely.geometry import Point
from sklearn.cluster import KMeans

from scenemotion.anchors import load_models, sample_anchors
from scenemotion.anchors.actions import CONTACT_PART
from scenemotion.anchors.optimize import optimize_anchors
from scenemotion.anchors.placement import SceneContext, score_candidates, select_candidate, transl_for
from scenemotion.anchors.sample import make_templates, refiner_inputs, with_heading
from scenemotion.body import load_body
from scenemotion.body.pose_code import rotmat_to_6d, rotmat_to_yaw, sixd_to_rotmat
from scenemotion.config import DEFAULT_ANCHORS, DEFAULT_PREPROCESS
from scenemotion.datasets.corpus.store import read_manifest
from scenemotion.datasets.rooms import load_furniture
from scenemotion.geometry.preprocess import preprocess_scene

ACTIONS = ("sit", "lie", "stand", "squat")
VARIANTS = (("Baseline (POSA placement)", False, False), ("Baseline + S", True, False),
            ("Baseline + S + R", True, True))


def diversity(features: np.ndarray, k: int = 20) -> tuple[float, float]:
    km = KMeans(n_clusters=min(k, len(features)), random_state=0, n_init=10).fit(features)
    sizes = np.bincount(km.labels_, minlength=km.n_clusters) / len(features)
    sizes = sizes[sizes > 0]
    entropy = float(-(sizes * np.log(sizes)).sum())
    dist = float(np.linalg.norm(features - km.cluster_centers_[km.labels_], axis=1).mean())
    return entropy, dist


def place_variant(ctx, models, body, x, z, templates, cands, action, use_s, use_r, config, seed):
    """Initial anchors (pose, orient, transl) of one sequence for one variant."""
    gen = torch.Generator().manual_seed(seed)
    D = models.pose.pose_dim
    n = len(templates)
    nodes, heights, yaw = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    placed: list[np.ndarray] = []
    for b in range(n):
        c, y, _ = select_candidate(ctx, cands[b], np.array(placed).reshape(-1, 2), config, gen, use_penalty=use_s)
        nodes[b], heights[b], yaw[b] = cands[b].nodes[c], cands[b].heights[c], cands[b].yaws[y]
        placed.append(nodes[b])
    cxy, fyaw, fh = nodes.copy(), yaw.copy(), heights.copy()
    if use_r:
        bps, anchor = refiner_inputs(ctx, x, yaw, nodes, heights, [action] * n, models.refiner.actions)
        with torch.no_grad():
            delta = models.refiner.decode(z, bps, anchor).numpy().astype(np.float64)
        h, ok = ctx.support_height(action, nodes + delta[:, :2], config)
        cxy = np.where(ok[:, None], nodes + delta[:, :2], nodes)
        fyaw = np.where(ok, yaw + delta[:, 2], yaw)
        fh = np.where(ok, h, heights)
    transl = np.stack([transl_for(templates[b], cxy[b], np.asarray(fh[b]), np.asarray(fyaw[b]), config.contact_gap_m)
                       for b in range(n)])
    canonical = rotmat_to_6d(sixd_to_rotmat(x[:, D:]))
    orient = with_heading(canonical, torch.as_tensor(fyaw, dtype=canonical.dtype))
    return x[:, :D].clone(), orient, torch.as_tensor(transl, dtype=torch.float32)


def plausibility(body, sdf, pose, orient, transl):
    with torch.no_grad():
        d = sdf(body(pose, orient, transl).vertices)
    return ((d >= 0).float().mean(1).numpy(), (d < 0).any(1).float().numpy(), (d.abs() < 0.02).any(1).float().numpy())


def semantic_ok(furniture, action: str, pelvis_xy: np.ndarray) -> np.ndarray:
    labels = {"sit": ("chair", "sofa", "bed"), "lie": ("bed", "sofa")}[action]
    polys = [it.footprint_polygon() for it in furniture.items if it.label in labels]
    return np.array([any(p.contains(Point(*xy)) for p in polys) for xy in pelvis_xy], dtype=float)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--checkpoints", default=DEFAULT_ANCHORS.checkpoint_dir)
    ap.add_argument("--per-action", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    corpus = Path(args.corpus)
    cache = args.cache or corpus / "cache"
    config = DEFAULT_ANCHORS.replace(checkpoint_dir=args.checkpoints)
    models = load_models(args.checkpoints)
    body = load_body("anny", "lowres")
    rooms = [r["room_id"] for r in read_manifest(corpus)["rooms"] if r["split"] == "test"]
    rows: dict[tuple[str, bool], dict[str, list]] = {}
    t_score = 0.0
    for room in rooms:
        scene = preprocess_scene(corpus / "rooms" / f"{room}.ply", DEFAULT_PREPROCESS, cache_root=cache)
        furniture = load_furniture(corpus / "rooms" / f"{room}.furniture.json")
        ctx = SceneContext(scene, room)
        for ai, action in enumerate(ACTIONS):
            gen = torch.Generator().manual_seed(args.seed * 1000 + ai)
            x, z = models.pose.sample([action] * args.per_action, generator=gen)
            D = models.pose.pose_dim
            templates = make_templates(body, x[:, :D], rotmat_to_6d(sixd_to_rotmat(x[:, D:])), [action] * len(x))
            t0 = time.perf_counter()
            cands = [score_candidates(ctx, t, config) for t in templates]
            t_score += time.perf_counter() - t0
            mask = torch.zeros(len(x), body.num_vertices, dtype=torch.bool)
            mask[:, body.parts[CONTACT_PART[action]]] = True
            for name, use_s, use_r in VARIANTS:
                pose, orient, transl = place_variant(ctx, models, body, x, z, templates, cands, action, use_s, use_r,
                                                     config, args.seed + 17 * ai)
                for opt in (False, True):
                    if opt:
                        res = optimize_anchors(body, ctx.torch_sdf, pose, orient, transl, mask, config)
                        p, o, t = res.pose, res.global_orient, res.transl
                    else:
                        p, o, t = pose, orient, transl
                    yaw = rotmat_to_yaw(sixd_to_rotmat(o)).numpy()
                    pos = np.concatenate([t.numpy(), np.cos(yaw)[:, None], np.sin(yaw)[:, None]], 1)
                    feats = np.concatenate([p.numpy(), pos], 1)
                    r = rows.setdefault((name, opt), {k: [] for k in ("ae", "ac", "pe", "pc", "nc", "c0", "c2",
                                                                      "sit", "lie")})
                    e, c = diversity(feats)
                    r["ae"].append(e)
                    r["ac"].append(c)
                    e, c = diversity(pos)
                    r["pe"].append(e)
                    r["pc"].append(c)
                    nc, c0, c2 = plausibility(body, ctx.torch_sdf, p, o, t)
                    r["nc"] += nc.tolist()
                    r["c0"] += c0.tolist()
                    r["c2"] += c2.tolist()
                    if action in ("sit", "lie"):
                        r[action] += semantic_ok(furniture, action, t.numpy()[:, :2]).tolist()
        print(f"room {room} done", flush=True)

    n_anchors = len(rooms) * len(ACTIONS) * args.per_action
    print(f"\nTest rooms: {', '.join(rooms)}; {args.per_action} anchors per action ({', '.join(ACTIONS)}), "
          f"one sequence per (room, action). Cells: w/o opt / w/ opt.\n")
    print("| Method | Anchor entropy ↑ | Anchor cluster ↑ | Position entropy ↑ | Position cluster ↑ |")
    print("|---|---|---|---|---|")
    for name, _, _ in VARIANTS:
        a, b = rows[(name, False)], rows[(name, True)]
        cell = lambda k: f"{np.mean(a[k]):.2f} / {np.mean(b[k]):.2f}"  # noqa: E731
        print(f"| {name} | {cell('ae')} | {cell('ac')} | {cell('pe')} | {cell('pc')} |")
    print("\n| Method | opt | non-collision ↑ | contact (any SDF < 0) ↑ | contact (any within 2 cm) ↑ | "
          "sit over seat ↑ | lie over bed/sofa ↑ |")
    print("|---|---|---|---|---|---|---|")
    for name, _, _ in VARIANTS:
        for opt in (False, True):
            r = rows[(name, opt)]
            print(f"| {name} | {'w/' if opt else 'w/o'} | {np.mean(r['nc']):.3f} | {np.mean(r['c0']):.3f} | "
                  f"{np.mean(r['c2']):.3f} | {np.mean(r['sit']):.3f} | {np.mean(r['lie']):.3f} |")

    # time per anchor at the default settings, through the public API
    scene = preprocess_scene(corpus / "rooms" / f"{rooms[0]}.ply", DEFAULT_PREPROCESS, cache_root=cache)
    t0 = time.perf_counter()
    out = sample_anchors(scene, list(ACTIONS), 5, args.seed, config, models=models, body=body, scene_name=rooms[0])
    total = time.perf_counter() - t0
    n = out.pose.shape[0] * out.pose.shape[1]
    tm = out.meta["timings_s"]
    print(f"\nTime per anchor (sample_anchors, defaults, {n} anchors in {rooms[0]}, 1 CPU thread): "
          f"{total / n:.3f} s — pose {tm['pose_s'] / n:.4f}, place {tm['place_s'] / n:.3f}, "
          f"refine {tm['refine_s'] / n:.4f}, optimise {tm['optimize_s'] / n:.3f} s; "
          f"candidate scoring in the benchmark: {t_score / n_anchors:.3f} s per pose")


if __name__ == "__main__":
    main()
