"""Training of the Neural Mapper on the corpus's walk clips (supplement, "Neural Mapper").

Walk frames of each room sequence are cut into 60-frame clips; the context is the BPS feature of the
cached BPS cell nearest the clip's centre, the target the clip's normalised moving direction
(end − start, in the floor plane). Loss: reconstruction of the direction distribution's expectation
plus KL. By default every clip also enters walked backwards (a corridor is walked both ways; the
latent code then picks the way, which is what makes one latent per path a consistent guidance), and
under the 8 symmetries of the square (rotations by 90° about the crop's vertical axis, and their
mirror images), each an exact copy of the clip in a room transformed the same way: the BPS feature
is recomputed from the scene's SDF at the basis points mapped back through the transform, and the
direction is transformed with the room (see `transformed_bps`).

    python -m scenemotion.planning.train --corpus CORPUS_DIR [--out data/checkpoints] [--steps 3000]
        [--no-symmetric] [--no-augment] [--only-if-better] [--cache DIR]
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
from scenemotion.errors import CheckpointError, ScenemotionError
from scenemotion.geometry.bps import bps_encode
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.corpus import Corpus, load_corpus, read_manifest
from scenemotion.nn.fit import adam_fit
from scenemotion.planning.astar import DIRECTION_UNITS
from scenemotion.planning.mapper import MODEL, NeuralMapper, load_mapper, save_mapper

#: angles (radians) of the 8 grid directions, the bins of the mapper's direction distribution
_BIN_ANGLES = np.arctan2(DIRECTION_UNITS[:, 1], DIRECTION_UNITS[:, 0])


@dataclass(frozen=True)
class MapperTrainConfig(_Config):
    """Training of the Neural Mapper on the corpus's walk clips (train split)."""

    clip_frames: int = 60  #: frames per clip (supplement)
    clip_stride: int = 10  #: frames from one clip's start to the next
    min_move_m: float = 0.1  #: clips moving less than this carry no direction and are dropped
    steps: int = 3000  #: Adam steps
    batch: int = 256
    lr: float = 1e-3
    kl_weight: float = 1e-2  #: weight of KL against the direction reconstruction
    #: also train on each clip walked backwards (same context, direction −d); docs/design.md, "Stage 2: planning"
    symmetric: bool = True
    augment: bool = True  #: also train on each clip under the 7 other symmetries of the square (exact; see module)
    seed: int = 0


@dataclass(frozen=True)
class ClipSet:
    """Walk clips of one split: BPS features (N, n_basis), unit directions (N, 2), and where they came from."""

    bps: np.ndarray  # (N, n_basis) float32
    dirs: np.ndarray  # (N, 2) float32, unit vectors in the floor plane
    room_of: np.ndarray  # (N,) index into `rooms`
    bps_cell: np.ndarray  # (N,) index of the room's BPS cell nearest the clip centre
    rooms: list[str]
    scenes: list[PreprocessedScene]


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


def load_clips(corpus_dir: str | Path, split: str, config: MapperTrainConfig,
               cache_root: str | Path | None) -> ClipSet:
    """The split's walk clips with the cached BPS feature of the BPS cell nearest each clip centre."""
    corpus = load_corpus(corpus_dir, split=split)
    clips = walk_clips(corpus, config.clip_frames, config.clip_stride, config.min_move_m)
    feats, dirs, room_of, cell, rooms, scenes = [], [], [], [], [], []
    for rid in sorted({c[0] for c in clips}):
        mesh = Path(corpus_dir) / "rooms" / f"{rid}.ply"
        if not mesh.exists():
            continue
        pre = preprocess_scene(mesh, DEFAULT_PREPROCESS, cache_root=cache_root)
        mine = [c for c in clips if c[0] == rid]
        _, idx = cKDTree(pre.bps.centers[:, :2]).query(np.stack([c[1] for c in mine]))
        feats.append(pre.bps.features[idx])
        dirs.append(np.stack([c[2] for c in mine]))
        room_of.append(np.full(len(mine), len(rooms)))
        cell.append(idx)
        rooms.append(rid)
        scenes.append(pre)
    if not feats:
        raise ScenemotionError(f"{corpus_dir}: no walk clips of {config.clip_frames} frames with a room mesh in "
                               f"split {split!r}; build a larger corpus (`scenemotion corpus build`)")
    return ClipSet(bps=np.concatenate(feats).astype(np.float32), dirs=np.concatenate(dirs).astype(np.float32),
                   room_of=np.concatenate(room_of), bps_cell=np.concatenate(cell), rooms=rooms, scenes=scenes)


def clip_dataset(corpus_dir: str | Path, split: str, config: MapperTrainConfig,
                 cache_root: str | Path | None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """BPS features (N, n_basis) and directions (N, 2) of the split's walk clips, and the rooms used."""
    clips = load_clips(corpus_dir, split, config, cache_root)
    return clips.bps, clips.dirs, clips.rooms


def square_symmetries() -> np.ndarray:
    """The 8 orthogonal maps (8, 2, 2) of the floor plane that keep the grid: rotations by k·90°, then mirrored."""
    out = []
    for mirror in (False, True):
        for k in range(4):
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            a = np.array([[c, -s], [s, c]]).round()
            out.append(a @ np.diag([1.0, -1.0]) if mirror else a)
    return np.stack(out)


def transformed_bps(scene: PreprocessedScene, cells: np.ndarray, a: np.ndarray) -> np.ndarray:
    """BPS features (N, n_basis) at BPS cells `cells` (N,) of the scene mapped by `a` (2, 2) about each crop centre.

    The room transformed about centre c is S' = c + A(S − c); A is orthogonal, so the distance from the basis
    point c + r·b to S' is the distance from c + r·Aᵀb to S, which the scene's SDF gives (as `bps_encode` does
    for b itself). The basis stays inside the unit ball, so the crop covers the same ball. The clip's direction
    maps to A·d. With A = I this reproduces the cached features.
    """
    basis = scene.bps.basis.astype(np.float64).copy()
    basis[:, :2] = basis[:, :2] @ a  # rows: (Aᵀ b)ᵀ = bᵀ A
    return bps_encode(scene.sdf, scene.bps.centers[cells], basis.astype(np.float32), scene.bps.radius_m)


def augmented(clips: ClipSet, symmetric: bool, augment: bool) -> tuple[np.ndarray, np.ndarray]:
    """Training features (M, n_basis) and directions (M, 2): each clip under every symmetry of the square
    (when `augment`), each also walked backwards (when `symmetric`)."""
    feats, dirs = [clips.bps], [clips.dirs]
    if augment:
        for a in square_symmetries()[1:]:
            part = np.empty_like(clips.bps)
            for r, scene in enumerate(clips.scenes):
                sel = clips.room_of == r
                part[sel] = transformed_bps(scene, clips.bps_cell[sel], a)
            feats.append(part)
            dirs.append((clips.dirs @ a.T).astype(np.float32))
    bps, d = np.concatenate(feats), np.concatenate(dirs)
    if symmetric:
        bps, d = np.concatenate([bps, bps]), np.concatenate([d, -d])
    return bps, d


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


def direction_bins(dirs: np.ndarray) -> np.ndarray:
    """Soft 8-bin targets (N, 8) of unit directions (N, 2): linear in angle between the two nearest bins."""
    theta = np.arctan2(dirs[:, 1], dirs[:, 0])
    diff = (theta[:, None] - _BIN_ANGLES[None] + np.pi) % (2 * np.pi) - np.pi
    w = np.clip(1.0 - np.abs(diff) / (np.pi / 4), 0.0, None)
    return w / w.sum(1, keepdims=True)


@torch.no_grad()
def evaluate_mapper(model: NeuralMapper, bps: np.ndarray, dirs: np.ndarray, seed: int = 0,
                    n_latents: int = 16) -> dict[str, float]:
    """How well the mapper's prior predicts held-out walking directions from the context alone.

    `direction_nll`: cross-entropy (nats) of the clips' soft direction bins under the direction distribution
    averaged over `n_latents` prior latents; a context-blind uniform guess scores ln 8 = 2.079, lower is
    better. `axis_error_deg`: angle between the clip's line of motion and the expected direction under one
    prior latent per clip, ignoring the sense (chance 45°). `direction_error_deg`: the same with the sense
    (chance 90°; a mapper trained on reversed clips too picks the sense from its latent, so this stays near
    90° by design and says little).
    """
    x = torch.as_tensor(bps)
    ctx = model.encode_context(x)
    z = torch.randn((n_latents, model.latent), generator=torch.Generator().manual_seed(seed))
    p = torch.stack([model.decode(ctx, zk) for zk in z]).mean(0).numpy().astype(np.float64)
    nll = float(-(direction_bins(dirs) * np.log(np.maximum(p, 1e-12))).sum(1).mean())
    zc = torch.randn((len(x), model.latent), generator=torch.Generator().manual_seed(seed + 1))
    e = (model.decode(ctx, zc) @ model.units).numpy()
    cos = np.clip((e * dirs).sum(1) / np.maximum(np.linalg.norm(e, axis=1), 1e-9), -1, 1)
    return {"direction_nll": nll, "axis_error_deg": float(np.degrees(np.arccos(np.abs(cos))).mean()),
            "direction_error_deg": float(np.degrees(np.arccos(cos)).mean())}


def direction_error_deg(model: NeuralMapper, bps: np.ndarray, dirs: np.ndarray, seed: int = 0) -> float:
    """Mean angle (degrees) between the clip direction and the expected direction under a prior latent."""
    return evaluate_mapper(model, bps, dirs, seed)["direction_error_deg"]


def train(corpus_dir: str | Path, out_dir: str | Path, config: MapperTrainConfig = MapperTrainConfig(),
          cache_root: str | Path | None = None, only_if_better: bool = False) -> tuple[Path, dict[str, Any]]:
    """Train on the corpus's train split, evaluate on its test split, write `<out_dir>/neural_mapper.pt`.

    With `only_if_better`, a checkpoint already in `out_dir` is evaluated on the same test clips and kept
    (nothing written, `metrics["written"]` False) when its `direction_nll` is lower than the new one's.
    """
    torch.set_num_threads(min(2, torch.get_num_threads()))
    t0 = time.perf_counter()
    clips = load_clips(corpus_dir, "train", config, cache_root)
    bps, dirs = augmented(clips, config.symmetric, config.augment)
    t_data = time.perf_counter() - t0
    model, metrics = fit_mapper(bps, dirs, config)
    metrics["train_clips"] = len(clips.bps)
    metrics["train_examples"] = len(bps)
    metrics["data_s"] = t_data
    metrics.update({f"train_{k}": v for k, v in evaluate_mapper(model, clips.bps, clips.dirs).items()})
    previous: dict[str, float] | None = None
    try:
        test = load_clips(corpus_dir, "test", config, cache_root)
        metrics["test_clips"] = len(test.bps)
        metrics["test_rooms"] = test.rooms
        metrics.update({f"test_{k}": v for k, v in evaluate_mapper(model, test.bps, test.dirs).items()})
        if only_if_better and (Path(out_dir) / f"{MODEL}.pt").exists():
            try:
                old, _ = load_mapper(out_dir)
                previous = evaluate_mapper(old, test.bps, test.dirs)
            except CheckpointError:
                previous = None
    except ScenemotionError:
        metrics["test_clips"] = 0
    metrics["train_s"] = time.perf_counter() - t0
    path = Path(out_dir) / f"{MODEL}.pt"
    if previous is not None:
        metrics.update({f"previous_test_{k}": v for k, v in previous.items()})
        if previous["direction_nll"] < metrics["test_direction_nll"]:
            metrics["written"] = False
            return path, metrics
    manifest = read_manifest(corpus_dir)
    metrics["written"] = True
    path = save_mapper(model, out_dir, {"training_config": config.to_dict(), "config_digest": config.digest(),
                                        "corpus_digest": manifest.get("digest"), "rooms": clips.rooms,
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
    ap.add_argument("--no-augment", action="store_true", help="do not add the clips under the square's symmetries")
    ap.add_argument("--only-if-better", action="store_true",
                    help="keep a checkpoint already in --out when it predicts the test directions better")
    args = ap.parse_args(argv)
    try:
        config = MapperTrainConfig(steps=args.steps, seed=args.seed, symmetric=not args.no_symmetric,
                                   augment=not args.no_augment)
        path, metrics = train(args.corpus, args.out, config, args.cache, args.only_if_better)
    except ScenemotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(path if metrics.get("written") else f"kept {path} (it predicts the test directions better)")
    print({k: round(v, 4) if isinstance(v, float) else v for k, v in metrics.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
