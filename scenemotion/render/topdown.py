"""Top-down figures of a room: the height map and walkable outline that every stage's PNG draws on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.atomic import atomic_path

#: the colour of each action in every figure (anchor plots, previews)
ACTION_COLORS = {"stand": "tab:blue", "walk": "tab:cyan", "squat": "tab:purple", "sit": "tab:red", "lie": "tab:orange"}


def room_axes(scene: PreprocessedScene) -> tuple[Any, Any, tuple[float, float, float, float]]:
    """A matplotlib figure and axes showing surface height above the floor (grey) and the walkable
    outline (green), in world metres; returns (fig, ax, extent)."""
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
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return fig, ax, extent


def save_figure(fig: Any, path: str | Path) -> Path:
    """Write the figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
