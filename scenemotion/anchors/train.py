"""Training of the stage-1 models on the corpus's train split (supplement, "Training and Inference Details").

Pose CVAE: reconstruction + KL on the corpus poses of the anchor actions. Place Refiner: each corpus
pose is assigned to one of the four grid candidates around its contact point and to one of the two
yaw candidates around its heading; the target is the offset back to the true placement.

    python -m scenemotion.anchors.train --corpus CORPUS_DIR [--out data/checkpoints] [--steps 3000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from scenemotion.anchors.actions import ANCHOR_ACTIONS, CONTACT_PART, SUPPORT
from scenemotion.anchors.checkpoints import POSE_MODEL, REFINER_MODEL
from scenemotion.anchors.cvae import PlaceRefiner, PoseCVAE
from scenemotion.anchors.placement import SceneContext
from scenemotion.anchors.sample import refiner_inputs
from scenemotion.body import load_body
from scenemotion.body.base import BodyModel
from scenemotion.body.pose_code import split_heading
from scenemotion.config import DEFAULT_ANCHORS, DEFAULT_PREPROCESS, AnchorConfig, AnchorTrainConfig
from scenemotion.errors import ScenemotionError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.io.checkpoints import save_checkpoint
from scenemotion.io.corpus import Corpus, load_corpus, read_manifest
from scenemotion.nn.fit import adam_fit


def pose_features(global_orient: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x = pose code ‖ heading-free root 6D (N, D + 6), yaw (N,)) of corpus frames."""
    yaw, canon = split_heading(torch.as_tensor(global_orient, dtype=torch.float32))
    return np.concatenate([pose, canon.numpy()], 1).astype(np.float32), yaw.numpy()


def _fit(model: torch.nn.Module, cvae, x: torch.Tensor, cond: dict[str, torch.Tensor], config: AnchorTrainConfig,
         seed_offset: int) -> dict[str, float]:
    """Adam on the CVAE loss over random minibatches; returns final-epoch metrics."""
    gen = torch.Generator().manual_seed(config.seed + seed_offset)
    torch.manual_seed(config.seed + seed_offset)
    cvae.set_normalisation(x)
    return adam_fit(model, lambda idx, g: cvae.loss(x[idx], {k: v[idx] for k, v in cond.items()}, config.kl_weight,
                                                    generator=g),
                    len(x), config.steps, config.batch, config.lr, gen)


def train_pose_cvae(x: np.ndarray, actions: np.ndarray, config: AnchorTrainConfig,
                    known: tuple[str, ...] = ANCHOR_ACTIONS) -> tuple[PoseCVAE, dict[str, Any]]:
    """Train the pose CVAE on `x` (N, D + 6) with action labels (N,)."""
    from scenemotion.anchors.actions import one_hot

    t = time.perf_counter()
    model = PoseCVAE(x.shape[1] - 6, known)
    model.train()
    xt = torch.as_tensor(x, dtype=torch.float32)
    metrics = _fit(model, model.cvae, xt, {"action": one_hot(list(actions), known)}, config, 0)
    metrics.update({"frames": int(len(x)), "train_s": time.perf_counter() - t,
                    "frames_per_action": {a: int((actions == a).sum()) for a in known}})
    return model, metrics


def refiner_examples(ctx: SceneContext, body: BodyModel, x: np.ndarray, yaw: np.ndarray, transl: np.ndarray,
                     global_orient: np.ndarray, pose: np.ndarray, actions: np.ndarray, anchor_config: AnchorConfig,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bps (N, n_basis), anchor vectors (N, ·), targets (N, 3) = Δx, Δy, Δyaw) for corpus frames of one room."""
    parts = {k: v.numpy() for k, v in body.parts.items()}
    contact = np.zeros((len(x), 2))
    with torch.no_grad():
        for s in range(0, len(x), 512):
            v = body(torch.as_tensor(pose[s:s + 512]), torch.as_tensor(global_orient[s:s + 512]),
                     torch.as_tensor(transl[s:s + 512])).vertices.numpy()
            for j, a in enumerate(actions[s:s + 512]):
                contact[s + j] = v[j, parts[CONTACT_PART[a]], :2].mean(0)
    g = anchor_config.candidate_stride_m
    floor = ctx.scene.floor
    step = max(1, int(round(g / floor.cell_m))) * floor.cell_m
    rel = (contact - floor.origin_xy) / step
    node = (np.floor(rel) + rng.integers(0, 2, size=rel.shape)) * step + floor.origin_xy
    dyaw_step = 2 * np.pi / anchor_config.yaws
    lo = np.floor(yaw / dyaw_step)
    cand_yaw = (lo + rng.integers(0, 2, size=len(yaw))) * dyaw_step
    dyaw = np.angle(np.exp(1j * (yaw - cand_yaw)))
    heights = np.zeros(len(x))
    for a in np.unique(actions):
        m = actions == a
        h, ok = ctx.support_height(str(a), node[m], anchor_config)
        if SUPPORT[str(a)] != "floor":
            h = np.where(ok, h, floor.floor_z + np.mean(anchor_config.seat_band_m))
        heights[m] = np.where(np.isfinite(h), h, floor.floor_z)
    bps, anchor = refiner_inputs(ctx, torch.as_tensor(x), cand_yaw, node, heights, list(actions), ANCHOR_ACTIONS)
    target = np.concatenate([contact - node, dyaw[:, None]], 1).astype(np.float32)
    return bps.numpy(), anchor.numpy(), target


def train_refiner(bps: np.ndarray, anchor: np.ndarray, target: np.ndarray, pose_dim: int, config: AnchorTrainConfig,
                  anchor_config: AnchorConfig = DEFAULT_ANCHORS) -> tuple[PlaceRefiner, dict[str, Any]]:
    t = time.perf_counter()
    model = PlaceRefiner(pose_dim, ANCHOR_ACTIONS, bps.shape[1], anchor_config.candidate_stride_m, anchor_config.yaws)
    model.train()
    metrics = _fit(model, model.cvae, torch.as_tensor(target),
                   {"bps": torch.as_tensor(bps), "anchor": torch.as_tensor(anchor)}, config, 1)
    metrics.update({"examples": int(len(target)), "train_s": time.perf_counter() - t,
                    "target_std": target.std(0).round(4).tolist()})
    return model, metrics


def _select(corpus: Corpus, per_action: int | None, rng: np.random.Generator) -> np.ndarray:
    idx = []
    for a in ANCHOR_ACTIONS:
        m = np.flatnonzero(corpus.action == a)
        if per_action is not None and len(m) > per_action:
            m = np.sort(rng.choice(m, per_action, replace=False))
        idx.append(m)
    return np.concatenate(idx)


def train_from_corpus(corpus_dir: str | Path, out_dir: str | Path = DEFAULT_ANCHORS.checkpoint_dir,
                      config: AnchorTrainConfig = AnchorTrainConfig(), anchor_config: AnchorConfig = DEFAULT_ANCHORS,
                      cache_root: str | Path | None = None, refiner: bool = True) -> dict[str, Path]:
    """Train both models on the corpus's train split and write their checkpoints; returns {model: .pt path}."""
    # small MLPs: one thread is faster than two OpenMP threads on shared, busy cores
    torch.set_num_threads(1)
    corpus_dir = Path(corpus_dir)
    manifest = read_manifest(corpus_dir)
    train = load_corpus(corpus_dir, split="train")
    rng = np.random.default_rng(config.seed)
    sel = _select(train, None, rng)
    x, _ = pose_features(train.global_orient[sel], train.pose[sel])
    acts = train.action[sel].astype(str)
    sidecar = {"training_config": config.to_dict(), "training_config_digest": config.digest(),
               "anchor_config_digest": anchor_config.digest(), "corpus_digest": manifest["digest"],
               "corpus": str(corpus_dir), "actions": list(ANCHOR_ACTIONS)}
    pose_model, pose_metrics = train_pose_cvae(x, acts, config)
    out = {POSE_MODEL: save_checkpoint(pose_model, POSE_MODEL, out_dir,
                                  {"pose_dim": pose_model.pose_dim, "actions": list(ANCHOR_ACTIONS)},
                                  {**sidecar, "metrics": pose_metrics})}
    if not refiner:
        return out
    body = load_body("anny", "lowres")
    cache_root = Path(cache_root) if cache_root is not None else corpus_dir / "cache"
    train = train.select(train.source == "procedural")  # the Place Refiner needs the room: mocap has none
    sel = _select(train, config.refiner_frames_per_action, rng)
    parts = []
    for room in np.unique(train.room_id[sel]):
        r = sel[train.room_id[sel] == room]
        scene = preprocess_scene(corpus_dir / "rooms" / f"{room}.ply", DEFAULT_PREPROCESS, cache_root=cache_root)
        xr, yaw = pose_features(train.global_orient[r], train.pose[r])
        parts.append(refiner_examples(SceneContext(scene, str(room)), body, xr, yaw, train.transl[r],
                                      train.global_orient[r], train.pose[r], train.action[r].astype(str),
                                      anchor_config, rng))
    bps, anchor, target = (np.concatenate(p) for p in zip(*parts))
    ref_model, ref_metrics = train_refiner(bps, anchor, target, pose_model.pose_dim, config, anchor_config)
    out[REFINER_MODEL] = save_checkpoint(ref_model, REFINER_MODEL, out_dir,
                                    {"pose_dim": ref_model.pose_dim, "actions": list(ANCHOR_ACTIONS),
                                     "bps_dim": ref_model.bps_dim, "stride_m": ref_model.stride_m,
                                     "yaws": ref_model.yaws},
                                    {**sidecar, "metrics": ref_metrics})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scenemotion.anchors.train", description=__doc__.split("\n")[0])
    parser.add_argument("--corpus", required=True, help="corpus folder (scenemotion corpus build --out ...)")
    parser.add_argument("--out", default=DEFAULT_ANCHORS.checkpoint_dir, help="checkpoint folder")
    parser.add_argument("--cache", default=None, help="scene cache root (default CORPUS/cache)")
    parser.add_argument("--steps", type=int, default=AnchorTrainConfig.steps)
    parser.add_argument("--seed", type=int, default=AnchorTrainConfig.seed)
    args = parser.parse_args(argv)
    try:
        paths = train_from_corpus(args.corpus, args.out, AnchorTrainConfig(steps=args.steps, seed=args.seed),
                                  cache_root=args.cache)
    except ScenemotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    for name, path in paths.items():
        print(f"{name:<22} {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
