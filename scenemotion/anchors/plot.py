"""Top-down PNG of anchors over the room's height map (surface height above the floor)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scenemotion.anchors.sample import Anchors
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.atomic import atomic_path

_COLORS = {"stand": "tab:blue", "walk": "tab:cyan", "squat": "tab:purple", "sit": "tab:red", "lie": "tab:orange"}


def plot_anchors(scene: PreprocessedScene, anchors: Anchors, path: str | Path, title: str = "") -> Path:
    """Height map (grey), walkable floor (light), each anchor's joints and heading arrow, coloured by action."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    floor = scene.floor
    height = np.nan_to_num(floor.surface_z - floor.floor_z, nan=0.0)
    nx, ny = height.shape
    x0, y0 = floor.origin_xy
    half = floor.cell_m / 2
    extent = (x0 - half, x0 + (nx - 0.5) * floor.cell_m, y0 - half, y0 + (ny - 0.5) * floor.cell_m)
    fig, ax = plt.subplots(figsize=(7, 7 * ny / max(nx, 1) + 0.5))
    ax.imshow(height.T, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=2.0)
    ax.contour(floor.walkable.T.astype(float), levels=[0.5], origin="lower", extent=extent, colors="green",
               linewidths=0.5)
    seen = set()
    for k in range(anchors.n_samples):
        for i, a in enumerate(anchors.actions):
            j = anchors.joints[k, i]
            color = _COLORS.get(a, "black")
            ax.scatter(j[:, 0], j[:, 1], s=3, color=color, alpha=0.6, label=None if a in seen else a)
            seen.add(a)
            p = anchors.transl[k, i]
            yaw = anchors.yaw[k, i]
            face = np.array([np.sin(yaw), -np.cos(yaw)])  # rest body faces −Y; yaw rotates it about +z
            ax.arrow(p[0], p[1], 0.25 * face[0], 0.25 * face[1], head_width=0.06, color=color,
                     length_includes_head=True)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"anchors (seed {anchors.seed}); grey: surface height above floor")
    ax.legend(loc="upper right", fontsize=8, markerscale=3)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
