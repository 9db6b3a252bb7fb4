"""The stage-3 checkpoint: `data/checkpoints/completion.pt` (MotionCompletion) + `completion.json` sidecar
(training config, corpus digest, metrics, timings, the .pt's sha256), through `scenemotion.io.checkpoints`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from scenemotion.completion.model import MotionCompletion
from scenemotion.io.checkpoints import load_checkpoint, resolve_checkpoint_dir, save_checkpoint

MODEL = "completion"
TRAIN_HINT = "train it with `python -m scenemotion.completion.train --corpus CORPUS_DIR` (see README)"


def checkpoint_path(checkpoint_dir: str | Path) -> Path:
    """`<checkpoint_dir>/completion.pt` (a relative, absent dir resolves against the repository)."""
    return resolve_checkpoint_dir(checkpoint_dir) / f"{MODEL}.pt"


def load_completion(checkpoint_dir: str | Path) -> tuple[MotionCompletion, str]:
    """(model in eval mode, sha256 of the .pt); CheckpointError naming the file, with a hint to train, when
    it is missing or unusable."""
    model, sha = load_checkpoint(checkpoint_path(checkpoint_dir), MotionCompletion, "motion completion", TRAIN_HINT)
    return model, sha  # type: ignore[return-value]


def save_completion(model: MotionCompletion, out_dir: str | Path, sidecar: dict[str, Any]) -> Path:
    """Write `<out_dir>/completion.pt` and `completion.json` atomically; returns the .pt path.

    The 6 M weights are stored as float16 (12 MB instead of 25 MB, under the repository's 20 MB limit
    per file); they are trained and run in float32."""
    return save_checkpoint(model, MODEL, out_dir, init=model.init_kwargs(), sidecar=sidecar, half=True)


__all__ = ["MODEL", "TRAIN_HINT", "checkpoint_path", "load_completion", "save_completion"]
