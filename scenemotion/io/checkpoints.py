"""Trained model checkpoints: `<dir>/<model>.pt` (constructor kwargs + state dict) and a `<model>.json`
sidecar (training config, corpus digest, metrics, the .pt's sha256), both written atomically.

Every stage's models go through here, so a checkpoint's sha256 can enter the cache keys of the
stages that use it.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import torch

from scenemotion.errors import CheckpointError
from scenemotion.io.atomic import write_bytes_atomic, write_json_atomic

FORMAT = "scenemotion.checkpoint/1"


def save_checkpoint(model: torch.nn.Module, name: str, out_dir: str | Path, init: dict[str, Any],
                    sidecar: dict[str, Any], half: bool = False) -> Path:
    """Write `<out_dir>/<name>.pt` and `<name>.json`; returns the .pt path.

    `half`: store floating-point tensors as float16 (half the file; `load_checkpoint` casts them back
    into the model's float32 parameters), for models too large to ship in the repository otherwise."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = model.state_dict()
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "class": type(model).__name__, "init": init, "state": state}, buf)
    path = out_dir / f"{name}.pt"
    data = buf.getvalue()
    write_bytes_atomic(path, data)
    write_json_atomic(out_dir / f"{name}.json", {"format": FORMAT, "model": name,
                                                  "sha256": hashlib.sha256(data).hexdigest(),
                                                  "weights_dtype": "float16" if half else "float32", **sidecar})
    return path


def load_checkpoint(path: Path, cls: type, what: str, hint: str) -> tuple[torch.nn.Module, str]:
    """The model of class `cls` stored at `path` (in eval mode) and the file's sha256.

    A missing or unusable file raises CheckpointError naming it, with `hint` saying how to train one.
    """
    if not path.exists():
        raise CheckpointError(path, f"{what} checkpoint not found", hint)
    try:
        data = path.read_bytes()
        blob = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
        if blob.get("format") != FORMAT or blob.get("class") != cls.__name__:
            raise ValueError(f"expected a {cls.__name__} in format {FORMAT}")
        model = cls(**blob["init"])
        model.load_state_dict(blob["state"])
    except (OSError, RuntimeError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise CheckpointError(path, f"is not a usable checkpoint ({type(exc).__name__}: {exc})", hint) from exc
    model.eval()
    return model, hashlib.sha256(data).hexdigest()


def resolve_checkpoint_dir(checkpoint_dir: str | Path) -> Path:
    """`checkpoint_dir` as given, or, when it is relative and absent, relative to the repository root
    (so the shipped `data/checkpoints` is found from any working directory)."""
    d = Path(checkpoint_dir)
    if not d.is_absolute() and not d.exists():
        repo = Path(__file__).resolve().parents[2] / d
        if repo.exists():
            return repo
    return d
