"""Trained model checkpoints: `<dir>/<model>.pt` (constructor kwargs + state dict) and a `<model>.json`
sidecar (training config, corpus digest, metrics, the .pt's sha256), both written atomically.

Every stage's models go through here, so a checkpoint's sha256 can enter the cache keys of the
stages that use it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
from pathlib import Path
from typing import Any

import torch

from scenemotion.errors import CheckpointError
from scenemotion.io.atomic import write_bytes_atomic, write_json_atomic

FORMAT = "scenemotion.checkpoint/1"
#: set to 1 to load a checkpoint whose bytes no longer match its sidecar's sha256 (deliberately edited)
ALLOW_EDITED_ENV = "SCENEMOTION_ALLOW_EDITED_CHECKPOINTS"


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

    The bytes must match the sha256 in the `<model>.json` sidecar (unless ALLOW_EDITED_ENV is set), and
    they are unpickled with `weights_only=True`, so a checkpoint from shared storage cannot run code.
    A missing or unusable file raises CheckpointError naming it, with `hint` saying how to train one.
    """
    if not path.exists():
        raise CheckpointError(path, f"{what} checkpoint not found", hint)
    data = path.read_bytes()
    sha256 = hashlib.sha256(data).hexdigest()
    _verify_sidecar(path, sha256, hint)
    try:
        blob = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(path, "holds objects other than tensors and plain values, which scenemotion "
                                    "refuses to unpickle (loading it could run code)",
                              f"use a checkpoint written by scenemotion's training; {hint}") from exc
    except (OSError, RuntimeError, ValueError, EOFError) as exc:
        raise CheckpointError(path, f"is not a usable checkpoint ({type(exc).__name__}: {exc})", hint) from exc
    try:
        if not isinstance(blob, dict) or blob.get("format") != FORMAT or blob.get("class") != cls.__name__:
            raise ValueError(f"expected a {cls.__name__} in format {FORMAT}")
        model = cls(**blob["init"])
        model.load_state_dict(blob["state"])
    except (RuntimeError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(path, f"is not a usable checkpoint ({type(exc).__name__}: {exc})", hint) from exc
    model.eval()
    return model, sha256


def _verify_sidecar(path: Path, sha256: str, hint: str) -> None:
    """Raise CheckpointError unless `<model>.json` beside `path` records `sha256` (or edits are allowed)."""
    if os.environ.get(ALLOW_EDITED_ENV, "") not in ("", "0"):
        return
    sidecar = path.with_suffix(".json")
    try:
        recorded = json.loads(sidecar.read_text()).get("sha256")
    except FileNotFoundError:
        raise CheckpointError(path, f"has no sidecar {sidecar.name} to verify it against",
                              f"copy the sidecar with the checkpoint, or set {ALLOW_EDITED_ENV}=1 to trust it; "
                              f"{hint}") from None
    except (OSError, ValueError, AttributeError) as exc:
        raise CheckpointError(path, f"its sidecar {sidecar.name} is unreadable ({type(exc).__name__})",
                              f"restore the sidecar, or set {ALLOW_EDITED_ENV}=1 to trust the checkpoint; "
                              f"{hint}") from exc
    if recorded != sha256:
        raise CheckpointError(path, f"sha256 {sha256[:12]}… does not match its sidecar's {str(recorded)[:12]}… "
                                    "(corrupted, truncated or replaced)",
                              f"restore or retrain it, or set {ALLOW_EDITED_ENV}=1 if it was edited on purpose; "
                              f"{hint}")


def resolve_checkpoint_dir(checkpoint_dir: str | Path) -> Path:
    """`checkpoint_dir` as given, or, when it is relative and absent, relative to the repository root
    (so the shipped `data/checkpoints` is found from any working directory)."""
    d = Path(checkpoint_dir)
    if not d.is_absolute() and not d.exists():
        repo = Path(__file__).resolve().parents[2] / d
        if repo.exists():
            return repo
    return d
