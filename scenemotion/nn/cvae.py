"""The conditional VAE pieces every generative network here uses (anchor pose CVAE, Place Refiner, Neural
Mapper, Path Refiner, Motion Synthesizer): the reparameterised latent, its KL to N(0, I), prior draws.

Each draw takes an explicit `torch.Generator`: no global RNG state, so a seed gives the same latents."""

from __future__ import annotations

import torch
from torch import Tensor


def reparameterise(mu: Tensor, logvar: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """z = μ + ε · exp(½ log σ²) with ε ~ N(0, I) drawn from `generator`; shapes of `mu`."""
    eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
    return mu + eps * torch.exp(0.5 * logvar)


def kl_to_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(μ, σ²) ‖ N(0, I)) summed over the last (latent) axis, averaged over the batch; a scalar."""
    return (-0.5 * (1 + logvar - mu ** 2 - logvar.exp()).sum(-1)).mean()


def prior_latents(n: int, latent: int, generator: torch.Generator) -> Tensor:
    """(n, latent) draws of N(0, I) from `generator` (float32)."""
    return torch.randn((n, latent), generator=generator)
