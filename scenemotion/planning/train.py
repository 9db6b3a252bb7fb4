"""Training of the Neural Mapper on the corpus's walk clips (supplement, "Neural Mapper").

Walk frames of each room sequence are cut into 60-frame clips; the context is the BPS feature of the
cached BPS cell nearest the clip's centre, the target the clip's normalised moving direction
(end − start, in the floor plane). Loss: reconstruction of the direction distribution's expectation
plus KL. By default every clip also enters walked backwards (a corridor is walked both ways; the
latent code then picks the way, which is what makes one latent per path a consistent guidance).

    python -m scenemotion.planning.train --corpus CORPUS_DIR [--out data/checkpoints] [--steps 1500] [--no-symmetric]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from scenemotion.config import DEFAULT_PREPROCESS, _Config
from scenemotion.datasets.corpus.store import Corpus, load_corpus, read_manifest
from scenemotion.errors import ScenemotionError
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.planning.mapper import NeuralMapper, save_mapper
from scenemotion.training import adam_fit


@dataclass(frozen=True)
class MapperTrainConfig(_Config):
    """Training of the Neural Mapper on the corpus's walk clips (train split)."""

    clip_frames: int = 60  #: frames per clip (supplement)
    clip_stride: int = 10  #: frames from one clip's start to the next
    min_move_m: float = 0.1  #: clips moving less than this carry no direction and are dropped
    steps: int = 1500  #: Adam steps
    batch: int = 256
    lr: float = 1e-3
    kl_weight: float = 1e-2  #: weight of KL against the direction reconstruction
    symmetric: bool = True  #: also train on each clip walked backwards (same context, direction −d); see README
    seed: int = 0


def walk_clips(corpus: Corpus, clip_frames: int, stride: int,
               min_move_m: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(room_id, centre xy (2,), unit direction (2,)) of every walk clip of the corpus's room sequences."""
    out = []
    walk = corpus.action == "walk"
    for rid, sid in sorted(set(zip(corpus.room_id[walk], corpus.sequence_id[walk]))):
        sel = np.flatnonzero(walk & (corpus.room_id == rid) & (corpus.sequence_id == sid))
        sel = sel[np.argsort(corpus.frame[sel])]
        # contiguous runs of walk frames
        breaks = np.flatnonzero(np.diff(corpus.frame[sel]) != 1) + 1
        for run in np.split(sel, breaks):
            for a in range(0, len(run) - clip_frames + 1, stride):
                clip = corpus.transl[run[a:a + clip_frames], :2].astype(np.float64)
                d = clip[-1] - clip[0]
                if np.linalg.norm(d) < min_move_m:
                    continue
                out.append((str(rid), clip[clip_frames // 2], d / np.linalg.norm(d)))
    return out


def clip_dataset(corpus_dir: str | Path, split: str, config: MapperTrainConfig,
                 cache_root: str | Path | None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """BPS features (N, n_bps) and directions (N, 2) of the split's walk clips, and the rooms used."""
    corpus = load_corpus(corpus_dir, split=split)
    clips = walk_clips(corpus, config.clip_frames, config.clip_stride, config.min_move_m)
    feats, dirs, rooms = [], [], []
    for rid in sorted({c[0] for c in clips}):
        mesh = Path(corpus_dir) / "rooms" / f"{rid}.ply"
        if not mesh.exists():
            continue
        pre = preprocess_scene(mesh, DEFAULT_PREPROCESS, cache_root=cache_root)
        tree = cKDTree(pre.bps.centers[:, :2])
        mine = [c for c in clips if c[0] == rid]
        _, idx = tree.query(np.stack([c[1] for c in mine]))
        feats.append(pre.bps.features[idx])
        dirs.append(np.stack([c[2] for c in mine]))
        rooms.append(rid)
    if not feats:
        raise ScenemotionError(f"{corpus_dir}: no walk clips of {config.clip_frames} frames with a room mesh in "
                               f"split {split!r}; build a larger corpus (`scenemotion corpus build`)")
    return np.concatenate(feats).astype(np.float32), np.concatenate(dirs).astype(np.float32), rooms


def fit_mapper(bps: np.ndarray, dirs: np.ndarray, config: MapperTrainConfig,
               model: NeuralMapper | None = None) -> tuple[NeuralMapper, dict[str, float]]:
    """Adam on KL + direction reconstruction; returns the model (eval mode) and last-50-step metrics."""
    gen = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)
    x, d = torch.as_tensor(bps), torch.as_tensor(dirs)
    model = model or NeuralMapper(n_bps=x.shape[1])
    model.set_normalisation(x)
    metrics = adam_fit(model, lambda idx, g: model.loss(x[idx], d[idx], config.kl_weight, generator=g),
                       len(x), config.steps, config.batch, config.lr, gen)
    return model, metrics


@torch.no_grad()
def direction_error_deg(model: NeuralMapper, bps: np.ndarray, dirs: np.ndarray, seed: int = 0) -> float:
    """Mean angle (degrees) between the clip direction and the expected direction under a prior latent."""
    x = torch.as_tensor(bps)
    z = torch.randn((len(x), model.latent), generator=torch.Generator().manual_seed(seed))
    e = (model.decode(model.encode_context(x), z) @ model.units).numpy()
    cos = (e * dirs).sum(1) / np.maximum(np.linalg.norm(e, axis=1), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def train(corpus_dir: str | Path, out_dir: str | Path, config: MapperTrainConfig = MapperTrainConfig(),
          cache_root: str | Path | None = None) -> tuple[Path, dict[str, Any]]:
    torch.set_num_threads(min(2, torch.get_num_threads()))
    t0 = time.perf_counter()
    bps, dirs, rooms = clip_dataset(corpus_dir, "train", config, cache_root)
    if config.symmetric:
        bps, dirs = np.concatenate([bps, bps]), np.concatenate([dirs, -dirs])
    model, metrics = fit_mapper(bps, dirs, config)
    metrics["train_clips"] = len(bps)
    metrics["train_direction_error_deg"] = direction_error_deg(model, bps, dirs)
    try:
        tb, td, _ = clip_dataset(corpus_dir, "test", config, cache_root)
        metrics["test_clips"] = len(tb)
        metrics["test_direction_error_deg"] = direction_error_deg(model, tb, td)
    except ScenemotionError:
        metrics["test_clips"] = 0
    metrics["train_s"] = time.perf_counter() - t0
    manifest = read_manifest(corpus_dir)
    path = save_mapper(model, out_dir, {"training_config": config.to_dict(), "config_digest": config.digest(),
                                        "corpus_digest": manifest.get("digest"), "rooms": rooms,
                                        "metrics": metrics})
    return path, metrics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--out", default="data/checkpoints")
    ap.add_argument("--steps", type=int, default=MapperTrainConfig.steps)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--no-symmetric", action="store_true", help="do not add every clip walked backwards")
    args = ap.parse_args(argv)
    try:
        config = MapperTrainConfig(steps=args.steps, seed=args.seed, symmetric=not args.no_symmetric)
        path, metrics = train(args.corpus, args.out, config, args.cache)
    except ScenemotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(path)
    print({k: round(v, 4) if isinstance(v, float) else v for k, v in metrics.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
