"""Anchor model checkpoints: `data/checkpoints/<model>.pt` plus a `<model>.json` sidecar
(training config, corpus digest, metrics, sha256 of the .pt), written atomically.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scenemotion.anchors.cvae import PlaceRefiner, PoseCVAE
from scenemotion.io.checkpoints import load_checkpoint, resolve_checkpoint_dir

POSE_MODEL = "anchor_pose_cvae"
REFINER_MODEL = "anchor_place_refiner"
TRAIN_HINT = "train them with `python -m scenemotion.anchors.train --corpus CORPUS_DIR` (see README)"


@dataclass
class AnchorModels:
    """The trained pose CVAE and (optional) Place Refiner, with their checkpoint digests for cache keys."""

    pose: PoseCVAE
    refiner: PlaceRefiner | None = None
    digests: dict[str, str] | None = None


def load_models(checkpoint_dir: str | Path, refiner: bool = True) -> AnchorModels:
    """Load `anchor_pose_cvae.pt` (and `anchor_place_refiner.pt` when `refiner`) from `checkpoint_dir`."""
    d = resolve_checkpoint_dir(checkpoint_dir)
    pose, pose_sha = load_checkpoint(d / f"{POSE_MODEL}.pt", PoseCVAE, "anchor model", TRAIN_HINT)
    digests = {POSE_MODEL: pose_sha}
    ref = None
    if refiner:
        ref, ref_sha = load_checkpoint(d / f"{REFINER_MODEL}.pt", PlaceRefiner, "anchor model", TRAIN_HINT)
        digests[REFINER_MODEL] = ref_sha
    return AnchorModels(pose=pose, refiner=ref, digests=digests)  # type: ignore[arg-type]
