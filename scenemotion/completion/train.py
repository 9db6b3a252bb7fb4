"""Training of the stage-3 networks (supplement, "Path Refiner and Motion Synthesizer"): both CVAEs end to
end on M-frame corpus clips of the train split; reconstruction and sampling metrics on the test split.

    python -m scenemotion.completion.train --corpus CORPUS_DIR [--out data/checkpoints] [--steps N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from scenemotion.anchors.actions import ANCHOR_ACTIONS
from scenemotion.body import load_body
from scenemotion.body.base import BodyModel
from scenemotion.body.pose_code import geodesic_angle, sixd_to_rotmat
from scenemotion.completion.checkpoints import save_completion
from scenemotion.completion.clips import ClipSet, build_clips
from scenemotion.completion.model import CompletionOutput, MotionCompletion
from scenemotion.config import DEFAULT_COMPLETION, CompletionConfig, CompletionTrainConfig
from scenemotion.errors import ScenemotionError
from scenemotion.io.corpus import load_corpus, read_manifest
from scenemotion.nn.fit import adam_fit

#: how the corpus labels become anchor actions (recorded in the sidecar)
LABEL_MAPPING = ("steady labels kept; 'a_to_b' transitions and other labels take the nearest steady frame's label "
                 "in their sequence (earlier on ties)")


def make_model(pose_dim: int, config: CompletionTrainConfig, completion: CompletionConfig) -> MotionCompletion:
    return MotionCompletion(pose_dim, ANCHOR_ACTIONS, completion.frames, config.width, config.layers, config.heads,
                            config.ff, config.latent, config.dropout, config.patch, init_seed=config.seed)


def _lr_factor(step: int, config: CompletionTrainConfig) -> float:
    """Linear warm-up over `warmup_steps`, then cosine decay to 10 % at the last step."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    span = max(1, config.steps - config.warmup_steps)
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, (step - config.warmup_steps) / span)))


def train_model(train: ClipSet, config: CompletionTrainConfig = CompletionTrainConfig(),
                completion: CompletionConfig = DEFAULT_COMPLETION, log: Callable[[str], None] | None = None,
                log_every: int = 50) -> tuple[MotionCompletion, dict[str, Any]]:
    """Adam on `MotionCompletion.loss` over random minibatches of `train` (seeded; no global RNG);
    returns the model in eval mode, its weights rounded to the float16 values its checkpoint stores
    (so evaluation and a save/load round trip see the shipped model), and the training metrics
    (last-50-step means, loss curve, timings)."""
    t0 = time.perf_counter()
    model = make_model(train.pose.shape[2], config, completion)
    model.set_normalisation(train.target(), torch.as_tensor(train.scene))
    gen = torch.Generator().manual_seed(config.seed)
    curve: list[dict[str, float]] = []
    window: list[dict[str, float]] = []

    def on_step(step: int, parts: dict[str, float]) -> None:
        window.append(parts)
        if (step + 1) % log_every == 0 or step + 1 == config.steps:
            mean = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            curve.append({"step": step + 1, "elapsed_s": round(time.perf_counter() - t0, 1),
                          **{k: round(v, 5) for k, v in mean.items()}})
            window.clear()
            if log is not None:
                log(f"step {step + 1:>5}/{config.steps}  {time.perf_counter() - t0:7.1f} s  "
                    + "  ".join(f"{k} {v:.4f}" for k, v in mean.items()))

    final = adam_fit(model, lambda idx, g: model.loss(train.condition(idx.numpy()), train.target(idx.numpy()), g,
                                                      config.kl_weight, config.vel_weight),
                     len(train), config.steps, config.batch, config.lr, gen,
                     lr_factor=lambda s: _lr_factor(s, config), grad_clip=config.grad_clip, on_step=on_step)
    round_to_half(model)
    train_s = time.perf_counter() - t0
    return model, {"final": final, "curve": curve, "train_s": train_s,
                   "s_per_step": train_s / max(1, config.steps), "clips": len(train)}


def round_to_half(model: torch.nn.Module) -> None:
    """Round every floating-point tensor of the state dict (what a checkpoint stores; derived buffers
    such as the positional encoding are rebuilt on load and stay exact) to its nearest float16 value,
    in place, kept float32."""
    with torch.no_grad():
        for t in model.state_dict().values():
            if t.is_floating_point():
                t.copy_(t.half().float())


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(torch.atan2(torch.sin(a - b), torch.cos(a - b)).abs())


def _joints(body: BodyModel, out_pose: torch.Tensor, orient: torch.Tensor, transl: torch.Tensor) -> torch.Tensor:
    """(B, M, J, 3) local joint positions of (B, M, ·) motions, in chunks."""
    b, m = out_pose.shape[:2]
    flat = lambda x: x.reshape(b * m, -1)  # noqa: E731
    p, o, t = flat(out_pose), flat(orient), flat(transl)
    js = []
    with torch.no_grad():
        for s in range(0, len(p), 2048):
            js.append(body(p[s:s + 2048], o[s:s + 2048], t[s:s + 2048]).joints.float())
    return torch.cat(js).reshape(b, m, -1, 3)


def _motion_errors(out: CompletionOutput, clips: ClipSet, idx: np.ndarray) -> dict[str, float]:
    tgt = clips.target(idx)
    r = lambda x: round(float(x), 5)  # noqa: E731
    return {"pelvis_m": r((out.transl - tgt.transl).norm(dim=-1).mean()),
            "yaw_deg": r(_angle_deg(out.yaw, tgt.yaw).mean()),
            "pose_code_rmse": r(((out.pose - tgt.pose) ** 2).mean().sqrt()),
            "root_tilt_deg": r(torch.rad2deg(geodesic_angle(sixd_to_rotmat(out.canonical_orient),
                                                            sixd_to_rotmat(tgt.canonical_orient))).mean())}


def evaluate(model: MotionCompletion, clips: ClipSet, config: CompletionTrainConfig = CompletionTrainConfig(),
             body: BodyModel | None = None, seed: int = 0) -> dict[str, Any]:
    """Test metrics (metres, degrees, 6D units).

    `reconstruction`: posterior means of every clip. `sampled` / `sampled_no_refiner`: prior samples
    (seed `seed`) on `eval_clips` clips spread evenly over the split: distance of the first / last
    pelvis to the start / end anchor, the mean pelvis step per frame (and the ground truth's), the
    same errors against the ground-truth clip, and the mean pelvis distance between two samples of
    the same condition (diversity). `mpjpe_m`: mean per-joint position error (body model joints).
    """
    t0 = time.perf_counter()
    r = lambda x: round(float(x), 5)  # noqa: E731
    recon_parts = []
    for s in range(0, len(clips), 128):
        idx = np.arange(s, min(len(clips), s + 128))
        out = model.reconstruct(clips.condition(idx), clips.target(idx))
        recon_parts.append((len(idx), _motion_errors(out, clips, idx)))
    n = sum(k for k, _ in recon_parts)
    recon = {key: r(sum(k * e[key] for k, e in recon_parts) / n) for key in recon_parts[0][1]}

    body = body if body is not None else load_body("anny", "lowres")
    sel = np.unique(np.linspace(0, len(clips) - 1, min(config.eval_clips, len(clips))).astype(int))
    cond, tgt = clips.condition(sel), clips.target(sel)
    gt_joints = _joints(body, tgt.pose, _global(tgt.canonical_orient, tgt.yaw), tgt.transl)
    out = model.reconstruct(cond, tgt)
    recon["mpjpe_m"] = r((_joints(body, out.pose, out.global_orient(), out.transl) - gt_joints).norm(dim=-1).mean())
    moving = (tgt.transl[:, -1, :2] - tgt.transl[:, 0, :2]).norm(dim=-1) >= 0.5
    gt_step = (tgt.transl[:, 1:, :2] - tgt.transl[:, :-1, :2]).norm(dim=-1).mean(1)

    def sampled(path_refiner: bool) -> dict[str, float]:
        a = model.sample(cond, torch.Generator().manual_seed(seed), path_refiner=path_refiner)
        b = model.sample(cond, torch.Generator().manual_seed(seed + 1), path_refiner=path_refiner)
        step = (a.transl[:, 1:, :2] - a.transl[:, :-1, :2]).norm(dim=-1).mean(1)
        res = {"start_anchor_m": r((a.transl[:, 0] - cond.start_transl).norm(dim=-1).mean()),
               "end_anchor_m": r((a.transl[:, -1] - cond.end_transl).norm(dim=-1).mean()),
               "end_anchor_xy_m": r((a.transl[:, -1, :2] - cond.end_transl[:, :2]).norm(dim=-1).mean()),
               "end_yaw_deg": r(_angle_deg(a.yaw[:, -1], cond.end_yaw).mean()),
               "step_m": r(step.mean()), "gt_step_m": r(gt_step.mean()),
               "step_moving_m": r(step[moving].mean()) if moving.any() else float("nan"),
               "gt_step_moving_m": r(gt_step[moving].mean()) if moving.any() else float("nan"),
               "pelvis_between_samples_m": r((a.transl - b.transl).norm(dim=-1).mean()),
               "pose_code_between_samples_rmse": r(((a.pose - b.pose) ** 2).mean().sqrt()),
               **{f"vs_gt_{k}": v for k, v in _motion_errors(a, clips, sel).items()}}
        res["vs_gt_mpjpe_m"] = r((_joints(body, a.pose, a.global_orient(), a.transl) - gt_joints).norm(dim=-1).mean())
        return res

    metrics = {"clips": len(clips), "eval_clips": int(len(sel)), "moving_eval_clips": int(moving.sum()),
               "reconstruction": recon, "sampled": sampled(True), "sampled_no_refiner": sampled(False)}
    metrics["eval_s"] = round(time.perf_counter() - t0, 2)
    return metrics


def _global(canonical: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    return CompletionOutput(torch.zeros(*yaw.shape, 3), yaw, canonical, torch.zeros(0)).global_orient()


def train_from_corpus(corpus_dir: str | Path, out_dir: str | Path = DEFAULT_COMPLETION.checkpoint_dir,
                      config: CompletionTrainConfig = CompletionTrainConfig(),
                      completion: CompletionConfig = DEFAULT_COMPLETION, cache_root: str | Path | None = None,
                      log: Callable[[str], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """Build the clips, train, evaluate on the test split and write `completion.pt` + `completion.json`;
    returns (the .pt path, the sidecar)."""
    torch.set_num_threads(config.threads)
    t0 = time.perf_counter()
    corpus_dir = Path(corpus_dir)
    manifest = read_manifest(corpus_dir)
    kw = dict(frames=completion.frames, stride=config.clip_stride, scene_points=completion.scene_points,
              context_half_m=completion.context_half_m, cache_root=cache_root)
    train = build_clips(load_corpus(corpus_dir, "train"), corpus_dir, seed=config.seed, **kw)
    test = build_clips(load_corpus(corpus_dir, "test"), corpus_dir, seed=config.seed + 1, **kw)
    clips_s = time.perf_counter() - t0
    if log is not None:
        log(f"{len(train)} train clips, {len(test)} test clips ({clips_s:.1f} s)")
    model, train_metrics = train_model(train, config, completion, log)
    test_metrics = evaluate(model, test, config, seed=config.seed)
    train_eval = evaluate(model, train.select(np.unique(np.linspace(0, len(train) - 1, len(test)).astype(int))),
                          config, seed=config.seed)
    sidecar = {"training_config": config.to_dict(), "training_config_digest": config.digest(),
               "completion_config_digest": completion.digest(), "corpus_digest": manifest["digest"],
               "corpus": str(corpus_dir), "actions": list(ANCHOR_ACTIONS), "label_mapping": LABEL_MAPPING,
               "frames": completion.frames, "scene_points": completion.scene_points,
               "context_half_m": completion.context_half_m,
               "parameters": int(sum(p.numel() for p in model.parameters())),
               "metrics": {"train": {**train_metrics["final"], "clips": len(train),
                                     "reconstruction": train_eval["reconstruction"],
                                     "sampled": train_eval["sampled"]},
                           "test": test_metrics},
               "loss_curve": train_metrics["curve"],
               "timings_s": {"clips": round(clips_s, 1), "train": round(train_metrics["train_s"], 1),
                             "per_step": round(train_metrics["s_per_step"], 3),
                             "eval": round(test_metrics["eval_s"] + train_eval["eval_s"], 1),
                             "total": round(time.perf_counter() - t0, 1), "threads": config.threads}}
    path = save_completion(model, out_dir, sidecar)
    return path, sidecar


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scenemotion.completion.train", description=__doc__.split("\n")[0])
    parser.add_argument("--corpus", required=True, help="corpus folder (scenemotion corpus build --out ...)")
    parser.add_argument("--out", default=DEFAULT_COMPLETION.checkpoint_dir, help="checkpoint folder")
    parser.add_argument("--cache", default=None, help="scene cache root (default CORPUS/cache)")
    parser.add_argument("--steps", type=int, default=CompletionTrainConfig.steps)
    parser.add_argument("--batch", type=int, default=CompletionTrainConfig.batch)
    parser.add_argument("--seed", type=int, default=CompletionTrainConfig.seed)
    parser.add_argument("--kl-weight", type=float, default=CompletionTrainConfig.kl_weight)
    parser.add_argument("--threads", type=int, default=CompletionTrainConfig.threads)
    args = parser.parse_args(argv)
    try:
        config = CompletionTrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, kl_weight=args.kl_weight,
                                       threads=args.threads)
        path, sidecar = train_from_corpus(args.corpus, args.out, config, cache_root=args.cache,
                                          log=lambda s: print(s, file=sys.stderr, flush=True))
    except ScenemotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(json.dumps({"checkpoint": str(path), "metrics": sidecar["metrics"], "timings_s": sidecar["timings_s"]},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
