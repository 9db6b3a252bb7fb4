"""Neural Mapper (paper §3.3, supplement): a CVAE that maps a cell's BPS context and a latent code to
a distribution over the 8 moving directions; its normalised probabilities are the A* feasibility m.

Context: the 1024-d BPS feature of the 2 × 2 × 2 m cage, encoded by two FC layers to 256-d (computed
once per scene). Encoder: [context, direction (2)] → 2-layer MLP (256) → μ, log σ² (32). Decoder:
[context, z] → 2-layer MLP (256) → softmax over 8 directions. Loss: KL + ‖E_p[u_k] − d‖², with u_k the
unit vectors of the 8 directions and d the normalised moving direction of a 60-frame corpus clip.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from scenemotion.io.checkpoints import load_checkpoint, resolve_checkpoint_dir, save_checkpoint
from scenemotion.nn.cvae import kl_to_standard_normal, prior_latents, reparameterise
from scenemotion.planning.astar import DIRECTION_UNITS
from scenemotion.threads import single_thread

MODEL = "neural_mapper"
TRAIN_HINT = "train it with `python -m scenemotion.planning.train --corpus CORPUS_DIR` (see README)"


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class NeuralMapper(nn.Module):
    """CVAE over moving directions conditioned on BPS context; `feasibility` gives m (N, 8) in [0, 1]."""

    def __init__(self, n_bps: int = 1024, hidden: int = 256, latent: int = 32) -> None:
        super().__init__()
        self.n_bps, self.hidden, self.latent = n_bps, hidden, latent
        self.context = nn.Sequential(nn.Linear(n_bps, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.encoder = _mlp(hidden + 2, hidden, 2 * latent)
        self.decoder = _mlp(hidden + latent, hidden, 8)
        self.register_buffer("bps_mean", torch.zeros(n_bps))
        self.register_buffer("bps_std", torch.ones(n_bps))
        self.register_buffer("units", torch.as_tensor(DIRECTION_UNITS, dtype=torch.float32))

    def init_kwargs(self) -> dict[str, int]:
        return {"n_bps": self.n_bps, "hidden": self.hidden, "latent": self.latent}

    def set_normalisation(self, bps: torch.Tensor) -> None:
        self.bps_mean.copy_(bps.mean(0))
        self.bps_std.copy_(bps.std(0).clamp_min(1e-4))

    def encode_context(self, bps: torch.Tensor) -> torch.Tensor:
        """(N, n_bps) BPS features → (N, hidden) context features."""
        return self.context((bps - self.bps_mean) / self.bps_std)

    def encode(self, ctx: torch.Tensor, direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(torch.cat([ctx, direction], 1)).chunk(2, dim=1)
        return mu, logvar.clamp(-10, 10)

    def decode(self, ctx: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Direction probabilities (N, 8) for contexts (N, hidden) and latents (N, latent) or (latent,)."""
        if z.dim() == 1:
            z = z.expand(len(ctx), -1)
        return torch.softmax(self.decoder(torch.cat([ctx, z], 1)), dim=1)

    def loss(self, bps: torch.Tensor, direction: torch.Tensor, kl_weight: float,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        ctx = self.encode_context(bps)
        mu, logvar = self.encode(ctx, direction)
        z = reparameterise(mu, logvar, generator)
        expected = self.decode(ctx, z) @ self.units
        rec = ((expected - direction) ** 2).sum(1).mean()
        kl = kl_to_standard_normal(mu, logvar)
        loss = rec + kl_weight * kl
        return loss, {"loss": float(loss.detach()), "rec": float(rec.detach()), "kl": float(kl.detach())}

    def sample_latents(self, n: int, seed: int) -> torch.Tensor:
        """`n` latent codes (n, latent) from N(0, I), the same for the same seed."""
        return prior_latents(n, self.latent, torch.Generator().manual_seed(int(seed)))

    @torch.no_grad()
    def decoder_context(self, ctx: torch.Tensor) -> torch.Tensor:
        """The context's share (N, hidden) of the decoder's first layer, constant for a scene (bias included)."""
        first = self.decoder[0]
        return ctx @ first.weight[:, :self.hidden].T + first.bias

    @torch.no_grad()
    def feasibility_from(self, pre: torch.Tensor, z: torch.Tensor) -> np.ndarray:
        """`feasibility` from `decoder_context(ctx)` (N, hidden) and one latent (latent,): per path only the
        latent's share of the first layer and the rest of the decoder run."""
        first = self.decoder[0]
        with single_thread():
            h = torch.relu(pre + first.weight[:, self.hidden:] @ z)
            p = torch.softmax(self.decoder[2:](h), dim=1)
        return (p / p.max(1, keepdim=True).values).numpy().astype(np.float32)

    @torch.no_grad()
    def feasibility(self, ctx: torch.Tensor, z: torch.Tensor) -> np.ndarray:
        """m (N, 8) float32 in [0, 1]: probabilities divided by their maximum (the favoured direction costs 0).

        Runs on one intra-op thread: the batch (one row per BPS cell) is too small for threads to pay,
        and on a busy machine their spin-waits cost 20x (3 ms → 78 ms measured on 2 shared cores).
        """
        with single_thread():
            p = self.decode(ctx, z)
        return (p / p.max(1, keepdim=True).values).numpy().astype(np.float32)


def save_mapper(model: NeuralMapper, out_dir: str | Path, sidecar: dict[str, Any]) -> Path:
    """Write `<out_dir>/neural_mapper.pt` and its JSON sidecar atomically; returns the .pt path."""
    return save_checkpoint(model, MODEL, out_dir, model.init_kwargs(), sidecar)


def load_mapper(checkpoint_dir: str | Path) -> tuple[NeuralMapper, str]:
    """Load `neural_mapper.pt` from `checkpoint_dir` (relative paths also tried from the repository root)."""
    path = resolve_checkpoint_dir(checkpoint_dir) / f"{MODEL}.pt"
    return load_checkpoint(path, NeuralMapper, "Neural Mapper", TRAIN_HINT)  # type: ignore[return-value]
