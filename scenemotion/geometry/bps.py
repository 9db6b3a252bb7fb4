"""Basis point set (BPS) features of local scene context (Prokudin et al. 2019, as used by PLACE).

A fixed set of random basis points in the unit ball; a 2 x 2 x 2 m crop of the scene around a
centre is mapped onto that ball (scale 1 / `radius_m`), and the feature is, per basis point, the
distance to the nearest scene surface in those normalised units. The distance comes from the
scene's SDF, which is exact at grid samples and trilinear between them; the nearest surface may
lie outside the crop (PLACE restricts it to the crop's points), which only matters for basis points
farther from every surface inside the crop than the crop's own border.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenemotion.geometry.sdf import SDFGrid

_CHUNK_CENTERS = 256


@dataclass(frozen=True)
class BPSFeatures:
    """Features (N, n_basis) float32 at N crop centres (N, 3), with the cells (N, 2) they belong to."""

    basis: np.ndarray  # (n_basis, 3) float32, inside the unit ball
    radius_m: float
    cells: np.ndarray  # (N, 2) int32 map indices
    centers: np.ndarray  # (N, 3) float32 world positions
    features: np.ndarray  # (N, n_basis) float32


def basis_points(n: int, seed: int) -> np.ndarray:
    """`n` points uniform in the unit ball, the same for the same (n, seed) on every machine."""
    rng = np.random.default_rng(seed)
    direction = rng.standard_normal((n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = rng.random(n) ** (1.0 / 3.0)
    return (direction * radius[:, None]).astype(np.float32)


def bps_encode(sdf: SDFGrid, centers: np.ndarray, basis: np.ndarray, radius_m: float) -> np.ndarray:
    """BPS features (N, n_basis) of the crops centred at `centers` (N, 3)."""
    centers = np.asarray(centers, dtype=np.float64)
    offsets = basis.astype(np.float64) * radius_m
    out = np.empty((len(centers), len(basis)), dtype=np.float32)
    for start in range(0, len(centers), _CHUNK_CENTERS):
        c = centers[start:start + _CHUNK_CENTERS]
        pts = c[:, None, :] + offsets[None, :, :]
        out[start:start + len(c)] = np.abs(sdf.query(pts)) / radius_m
    return out
