"""Differentiable SDF lookup in torch, for the stages that optimise bodies against the scene.

Same interpolation as `sdf.trilinear` (trilinear inside the grid; outside, the clamped value continued
by the distance to the grid box, with the clamped value's sign), written with torch ops so that autograd
gives the gradient w.r.t. points.
Kept apart from `sdf.py` so that preprocessing never pays for importing torch.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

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


class GridSampleSDF:
    """A `TorchSDF`'s lookup through one `grid_sample` call: the same values and gradients (trilinear
    inside the grid; outside, the clamped value continued by the distance to the grid box with its sign),
    several times faster forward and backward on CPU than TorchSDF's eight gathers; call it on points `(..., 3)`
    for SDF values `(...)`."""

    def __init__(self, sdf: TorchSDF) -> None:
        # grid_sample indexes (x, y, z) = (W, H, D): store the volume as (1, 1, nz, ny, nx)
        self.volume = sdf.values.permute(2, 1, 0).contiguous()[None, None]
        hi = (sdf.shape - 1).to(sdf.values.dtype)
        self.half_extent = hi * sdf.voxel_m / 2  # (3,) metres from the grid centre to its faces
        self.inv_half_extent = 1.0 / self.half_extent
        self.centre = sdf.origin + self.half_extent
        self._grid = (sdf.values, sdf.origin, sdf.voxel_m)
        self._arrays: dict[torch.dtype, tuple] = {}

    def numpy_arrays(self, dtype: torch.dtype) -> tuple:
        """`(values (nx, ny, nz), origin (3,), voxel_m)` as contiguous numpy of `dtype`, for compiled lookups
        (`optimize.fused`), cached per dtype."""
        if dtype not in self._arrays:
            values, origin, voxel = self._grid
            self._arrays[dtype] = (np.ascontiguousarray(values.detach().cpu().to(dtype).numpy()),
                                   np.ascontiguousarray(origin.detach().cpu().to(dtype).numpy()), float(voxel))
        return self._arrays[dtype]

    def __call__(self, points: Tensor) -> Tensor:
        flat = points.reshape(-1, 3).to(self.volume.dtype)
        g = (flat - self.centre) * self.inv_half_extent  # [-1, 1] inside the grid
        g_inside = g.clamp(-1.0, 1.0)
        value = F.grid_sample(self.volume, g_inside.reshape(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border",
                              align_corners=True).reshape(-1)
        if bool((g_inside != g).any()):  # some point off the grid: add its distance to the grid box
            outside_sq = ((g - g_inside) * self.half_extent).square().sum(-1)
            # sqrt has an infinite derivative at 0: only where the point is outside
            away = torch.where(outside_sq > 0, torch.sqrt(outside_sq.clamp(min=1e-20)), torch.zeros_like(value))
            value = value + torch.where(value.detach() < 0, -away, away)  # the border's sign continues
        return value.reshape(points.shape[:-1])
