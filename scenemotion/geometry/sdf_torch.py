"""Differentiable SDF lookup in torch, for the stages that optimise bodies against the scene.

Same interpolation as `sdf.trilinear` (trilinear inside the grid; outside, the clamped value continued
by the distance to the grid box, with the clamped value's sign), written with torch ops so that autograd
gives the gradient w.r.t. points.
Kept apart from `sdf.py` so that preprocessing never pays for importing torch.
"""

from __future__ import annotations

import torch

from scenemotion.geometry.sdf import SDFGrid


class TorchSDF:
    """An `SDFGrid` as tensors on `device`; call it on points (..., 3) to get SDF values (...)."""

    def __init__(self, grid: SDFGrid, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        self.values = torch.tensor(grid.values, dtype=dtype, device=device).contiguous()  # a copy: cached grids are read-only
        self.origin = torch.as_tensor(grid.spec.origin, dtype=dtype, device=device)
        self.voxel_m = float(grid.spec.voxel_m)
        self.shape = torch.tensor(grid.values.shape, device=device)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        flat = points.reshape(-1, 3).to(self.values.dtype)
        hi = (self.shape - 1).to(flat.dtype)
        u = (flat - self.origin) / self.voxel_m
        u_clamped = torch.minimum(torch.clamp(u, min=0.0), hi)
        outside = (u - u_clamped) * self.voxel_m
        i0 = torch.minimum(torch.floor(u_clamped.detach()).long(), self.shape - 2)
        f = u_clamped - i0.to(flat.dtype)
        nx, ny, nz = self.values.shape
        flat_values = self.values.reshape(-1)
        out = torch.zeros(len(flat), dtype=flat.dtype, device=flat.device)
        for corner in range(8):
            c = torch.tensor([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1], device=flat.device)
            idx = i0 + c
            v = flat_values[(idx[:, 0] * ny + idx[:, 1]) * nz + idx[:, 2]]
            wts = torch.where(c.bool(), f, 1.0 - f).prod(dim=1)
            out = out + v * wts
        # sqrt has an infinite derivative at 0: add a tiny epsilon only where the point is outside
        out_sq = (outside ** 2).sum(dim=1)
        away = torch.where(out_sq > 0, torch.sqrt(out_sq.clamp(min=1e-20)), torch.zeros_like(out_sq))
        out = out + torch.where(out.detach() < 0, -away, away)
        return out.reshape(points.shape[:-1])
