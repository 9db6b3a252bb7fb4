"""The result of preprocessing one scene: what every later stage reads (data only, no logic)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenemotion.config import PreprocessConfig
from scenemotion.geometry.bps import BPSFeatures
from scenemotion.geometry.floor import FloorMaps
from scenemotion.geometry.sdf import SDFGrid


@dataclass(frozen=True)
class PreprocessedScene:
    """SDF grid, floor/walkability maps, BPS features and (optional) per-voxel semantics of a scene."""

    scene_digest: str
    config: PreprocessConfig
    sdf: SDFGrid
    floor: FloorMaps
    bps: BPSFeatures
    labels: np.ndarray | None = None  # (nx, ny, nz) int16: label of the nearest face, per voxel
    label_names: dict[int, str] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    cache_hit: bool = False
    cache_uri: str | None = None

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        return self.sdf.spec.shape
