"""The two small CVAEs of stage 1 (supplement, "Network Architecture"): the action-conditioned pose
generator and the Place Refiner. Encoder and decoder are the same two-layer MLP of 256 units over
the sum of one fully-connected embedding per input; the latent is 32-d.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from scenemotion.nn.cvae import kl_to_standard_normal, prior_latents, reparameterise

LATENT = 32
HIDDEN = 256


class _SumMLP(nn.Module):
    """FC embedding of each named input, summed, then Linear-ReLU-Linear-ReLU-Linear to `out_dim`."""

    def __init__(self, in_dims: dict[str, int], out_dim: int, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.embed = nn.ModuleDict({k: nn.Linear(d, hidden) for k, d in in_dims.items()})
        self.mlp = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, out_dim))

    def forward(self, inputs: dict[str, Tensor]) -> Tensor:
        h = sum(self.embed[k](inputs[k]) for k in self.embed)
        return self.mlp(h)


@dataclass(frozen=True)
class CVAEOutput:
    recon: Tensor  #: (B, x_dim) in data units
    mu: Tensor  #: (B, LATENT)
    logvar: Tensor  #: (B, LATENT)


class MLPCVAE(nn.Module):
    """x (B, x_dim) given conditions `cond` {name: (B, d)}; data normalised by stored mean / std buffers."""

    def __init__(self, x_dim: int, cond_dims: dict[str, int], latent: int = LATENT, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.x_dim, self.latent = x_dim, latent
        self.cond_dims = dict(cond_dims)
        self.encoder = _SumMLP({"x": x_dim, **cond_dims}, 2 * latent, hidden)
        self.decoder = _SumMLP({"z": latent, **cond_dims}, x_dim, hidden)
        self.register_buffer("x_mean", torch.zeros(x_dim))
        self.register_buffer("x_std", torch.ones(x_dim))

    def set_normalisation(self, x: Tensor) -> None:
        self.x_mean.copy_(x.mean(0))
        self.x_std.copy_(x.std(0).clamp_min(1e-3))

    def encode(self, x: Tensor, cond: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """`(mu, logvar)`, each (B, latent)."""
        h = self.encoder({"x": (x - self.x_mean) / self.x_std, **cond})
        mu, logvar = h.chunk(2, dim=-1)
        return mu, logvar.clamp(-10, 10)

    def decode(self, z: Tensor, cond: dict[str, Tensor]) -> Tensor:
        """x (B, x_dim) in data units from latents z (B, latent)."""
        return self.decoder({"z": z, **cond}) * self.x_std + self.x_mean

    def forward(self, x: Tensor, cond: dict[str, Tensor], generator: torch.Generator | None = None) -> CVAEOutput:
        mu, logvar = self.encode(x, cond)
        return CVAEOutput(self.decode(reparameterise(mu, logvar, generator), cond), mu, logvar)

    def loss(self, x: Tensor, cond: dict[str, Tensor], kl_weight: float,
             generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, float]]:
        """Reconstruction (MSE in normalised units) + kl_weight × KL(q(z|x,c) || N(0, I))."""
        out = self.forward(x, cond, generator)
        rec = (((out.recon - x) / self.x_std) ** 2).mean()
        kl = kl_to_standard_normal(out.mu, out.logvar)
        return rec + kl_weight * kl, {"recon": rec.item(), "kl": kl.item()}

    @staticmethod
    def prior(n: int, latent: int = LATENT, seed: int | None = None,
              generator: torch.Generator | None = None) -> Tensor:
        """(n, latent) standard normal noise from `generator` (or a fresh one seeded with `seed`)."""
        if generator is None:
            generator = torch.Generator().manual_seed(0 if seed is None else int(seed))
        return prior_latents(n, latent, generator)


class PoseCVAE(nn.Module):
    """Scene-agnostic, action-conditioned pose generator: x = pose code (D) + yaw-free root orientation (6).

    The root orientation with its heading removed carries the body's tilt (lying, leaning); the
    heading itself is chosen by placement. `sample(actions, n, seed)` draws n poses per call.
    """

    def __init__(self, pose_dim: int, actions: tuple[str, ...], latent: int = LATENT, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.pose_dim, self.actions = pose_dim, tuple(actions)
        self.cvae = MLPCVAE(pose_dim + 6, {"action": len(self.actions)}, latent, hidden)

    def _cond(self, actions: list[str] | tuple[str, ...]) -> dict[str, Tensor]:
        from scenemotion.anchors.actions import one_hot

        return {"action": one_hot(list(actions), self.actions)}

    def encode(self, x: Tensor, actions: list[str] | tuple[str, ...]) -> tuple[Tensor, Tensor]:
        return self.cvae.encode(x, self._cond(actions))

    def decode(self, z: Tensor, actions: list[str] | tuple[str, ...]) -> Tensor:
        """(B, D + 6): pose code and yaw-free root orientation 6D."""
        return self.cvae.decode(z, self._cond(actions))

    @torch.no_grad()
    def sample(self, action: str | list[str], n: int = 1, seed: int | None = 0,
               generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """`(x (n, D + 6), z (n, latent))` for one action (or a list of n actions), noise from the seed."""
        actions = [action] * n if isinstance(action, str) else list(action)
        z = MLPCVAE.prior(len(actions), self.cvae.latent, seed=seed, generator=generator)
        return self.decode(z, actions), z


#: inputs of the Place Refiner's "initial anchor": pose (D + 6), cos/sin yaw (2), contact point relative
#: to the BPS crop centre (2), surface height above the floor (1), action one-hot
def refiner_anchor_dim(pose_dim: int, n_actions: int) -> int:
    return pose_dim + 6 + 2 + 2 + 1 + n_actions


class PlaceRefiner(nn.Module):
    """The paper's R: (Δx, Δy, Δyaw) given the BPS feature of the local crop and the initial anchor.

    Offsets are normalised by the candidate stride and the yaw step. At inference the decoder's
    latent is the pose noise of the anchor (so the offset is tied to the pose sample).
    """

    def __init__(self, pose_dim: int, actions: tuple[str, ...], bps_dim: int, stride_m: float, yaws: int,
                 latent: int = LATENT, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.pose_dim, self.actions, self.bps_dim = pose_dim, tuple(actions), bps_dim
        self.stride_m, self.yaws = float(stride_m), int(yaws)
        self.cvae = MLPCVAE(3, {"bps": bps_dim, "anchor": refiner_anchor_dim(pose_dim, len(self.actions))},
                            latent, hidden)

    def decode(self, z: Tensor, bps: Tensor, anchor: Tensor) -> Tensor:
        """(B, 3): Δx, Δy in metres and Δyaw in radians."""
        return self.cvae.decode(z, {"bps": bps, "anchor": anchor})
