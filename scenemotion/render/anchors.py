"""Top-down PNG of anchors over the room's height map (surface height above the floor)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.render.topdown import ACTION_COLORS, room_axes, save_figure


def plot_anchors(scene: PreprocessedScene, actions: Sequence[str], joints: np.ndarray, transl: np.ndarray,
                 yaw: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Height map (grey), walkable floor, each anchor's joints and heading arrow, coloured by action.

    `joints (K, N, J, 3)`, `transl (K, N, 3)` pelvis and `yaw (K, N)` of K samples of N anchors (`Anchors`)."""
    fig, ax, _ = room_axes(scene)
    seen = set()
    for k in range(len(transl)):
        for i, a in enumerate(actions):
            j = joints[k, i]
            color = ACTION_COLORS.get(a, "black")
            ax.scatter(j[:, 0], j[:, 1], s=3, color=color, alpha=0.6, label=None if a in seen else a)
            seen.add(a)
            p = transl[k, i]
            face = np.array([np.sin(yaw[k, i]), -np.cos(yaw[k, i])])  # rest body faces −Y; yaw rotates it about +z
            ax.arrow(p[0], p[1], 0.25 * face[0], 0.25 * face[1], head_width=0.06, color=color,
                     length_includes_head=True)
    ax.set_title(title or "anchors; grey: surface height above floor")
    ax.legend(loc="upper right", fontsize=8, markerscale=3)
    return save_figure(fig, path)
