"""Anchor model checkpoints: `data/checkpoints/<model>.pt` plus a `<model>.json` sidecar
(training config, corpus digest, metrics, sha256 of the .pt), written atomically.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from scenemotion.anchors.cvae import PlaceRefiner, PoseCVAE
from scenemotion.digest import sha256_file
from scenemotion.errors import CheckpointError
from scenemotion.io.atomic import write_bytes_atomic, write_json_atomic

POSE_MODEL = "anchor_pose_cvae"
REFINER_MODEL = "anchor_place_refiner"
FORMAT = "scenemotion.checkpoint/1"
TRAIN_HINT = "train them with `python -m scenemotion.anchors.train --corpus CORPUS_DIR` (see README)"


@dataclass
class AnchorModels:
    """The trained pose CVAE and (optional) Place Refiner, with their checkpoint digests for cache keys."""

    pose: PoseCVAE
    refiner: PlaceRefiner | None = None
    digests: dict[str, str] | None = None


def save_model(model: torch.nn.Module, name: str, out_dir: str | Path, init: dict[str, Any],
               sidecar: dict[str, Any]) -> Path:
    """Write `<out_dir>/<name>.pt` (init kwargs + state dict) and `<name>.json`; returns the .pt path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "class": type(model).__name__, "init": init, "state": model.state_dict()}, buf)
    path = out_dir / f"{name}.pt"
    write_bytes_atomic(path, buf.getvalue())
    write_json_atomic(out_dir / f"{name}.json", {"format": FORMAT, "model": name, "sha256": sha256_file(path),
                                                  **sidecar})
    return path


def _load(path: Path, cls: type) -> tuple[torch.nn.Module, str]:
    if not path.exists():
        raise CheckpointError(path, "anchor model checkpoint not found", TRAIN_HINT)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        if blob.get("format") != FORMAT or blob.get("class") != cls.__name__:
            raise ValueError(f"expected a {cls.__name__} in format {FORMAT}")
        model = cls(**blob["init"])
        model.load_state_dict(blob["state"])
    except (OSError, RuntimeError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise CheckpointError(path, f"is not a usable checkpoint ({type(exc).__name__}: {exc})", TRAIN_HINT) from exc
    model.eval()
    return model, sha256_file(path)


def resolve_checkpoint_dir(checkpoint_dir: str | Path) -> Path:
    """`checkpoint_dir` as given, or, when it is relative and absent, relative to the repository root
    (so the shipped `data/checkpoints` is found from any working directory)."""
    d = Path(checkpoint_dir)
    if not d.is_absolute() and not d.exists():
        repo = Path(__file__).resolve().parents[2] / d
        if repo.exists():
            return repo
    return d


def load_models(checkpoint_dir: str | Path, refiner: bool = True) -> AnchorModels:
    """Load `anchor_pose_cvae.pt` (and `anchor_place_refiner.pt` when `refiner`) from `checkpoint_dir`."""
    d = resolve_checkpoint_dir(checkpoint_dir)
    pose, pose_sha = _load(d / f"{POSE_MODEL}.pt", PoseCVAE)
    digests = {POSE_MODEL: pose_sha}
    ref = None
    if refiner:
        ref, ref_sha = _load(d / f"{REFINER_MODEL}.pt", PlaceRefiner)
        digests[REFINER_MODEL] = ref_sha
    return AnchorModels(pose=pose, refiner=ref, digests=digests)  # type: ignore[arg-type]


def read_sidecar(checkpoint_dir: str | Path, name: str) -> dict[str, Any]:
    return json.loads((Path(checkpoint_dir) / f"{name}.json").read_text())
