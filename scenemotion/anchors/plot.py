"""Top-down PNG of anchors over the room's height map (surface height above the floor)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scenemotion.anchors.sample import Anchors
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.topdown import room_axes, save_figure

_COLORS = {"stand": "tab:blue", "walk": "tab:cyan", "squat": "tab:purple", "sit": "tab:red", "lie": "tab:orange"}


def plot_anchors(scene: PreprocessedScene, anchors: Anchors, path: str | Path, title: str = "") -> Path:
    """Height map (grey), walkable floor (light), each anchor's joints and heading arrow, coloured by action."""
    fig, ax, _ = room_axes(scene)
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
    ax.set_title(title or f"anchors (seed {anchors.seed}); grey: surface height above floor")
    ax.legend(loc="upper right", fontsize=8, markerscale=3)
    return save_figure(fig, path)
