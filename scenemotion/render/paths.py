"""Top-down PNG of planned paths over the room's height map, with the walkable outline and avoid-regions."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.render.topdown import room_axes, save_figure


def plot_paths(scene: PreprocessedScene, paths_xy: Sequence[np.ndarray], path: str | Path, title: str = "",
               avoid_mask: np.ndarray | None = None, reference_xy: np.ndarray | None = None) -> Path:
    """Height map (grey), walkable outline (green), avoid-regions (red), paths `(P, 2)` each (colours), and
    a dashed reference path; written atomically."""
    import matplotlib.pyplot as plt

    fig, ax, extent = room_axes(scene)
    if avoid_mask is not None and avoid_mask.any():
        ax.contourf(avoid_mask.T.astype(float), levels=[0.5, 1.5], origin="lower", extent=extent, colors="red",
                    alpha=0.3)
    cmap = plt.get_cmap("viridis", max(len(paths_xy), 2))
    for k, xy in enumerate(paths_xy):
        ax.plot(xy[:, 0], xy[:, 1], color=cmap(k), lw=1.2, alpha=0.8)
    if reference_xy is not None:
        ax.plot(reference_xy[:, 0], reference_xy[:, 1], "k--", lw=1.2, label="standard A*")
        ax.legend(loc="upper right", fontsize=8)
    if len(paths_xy):
        ax.scatter(*paths_xy[0][0], marker="o", s=40, color="tab:blue", zorder=5)
        ax.scatter(*paths_xy[0][-1], marker="*", s=80, color="tab:red", zorder=5)
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)
