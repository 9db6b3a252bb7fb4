"""The evaluation's PNG figures: path overlays per room (Table 2), the K-means cluster histogram (Table 1) and
per-frame penetration without / with optimisation (Table 3). matplotlib (Agg), written atomically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.render.topdown import room_axes, save_figure

COLOURS = ("tab:gray", "tab:orange", "tab:purple", "tab:blue", "tab:green", "tab:brown", "tab:pink", "tab:olive")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_path_overlay(scene: PreprocessedScene, overlay: dict[str, Any], path: str | Path, title: str) -> Path:
    """The first start/goal pair's sampled paths of every method over the room (one colour per method), the
    standard-A* path dashed and the human walk dotted."""
    fig, ax, _ = room_axes(scene)
    for colour, (label, paths) in zip(COLOURS, overlay["paths"].items()):
        for k, xy in enumerate(paths):
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=0.9, alpha=0.45, label=label if k == 0 else None)
    ref = overlay["reference"]
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.4, label="standard A* (reference)")
    if overlay.get("human") is not None:
        h = overlay["human"]
        ax.plot(h[:, 0], h[:, 1], color="tab:red", ls=":", lw=1.8, label="human walk (corpus)")
    ax.scatter(*ref[0], marker="o", s=40, color="tab:blue", zorder=5)
    ax.scatter(*ref[-1], marker="*", s=90, color="tab:red", zorder=5)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


def plot_cluster_histogram(table1: dict[str, Any], path: str | Path) -> Path:
    """Mean share of anchors per K-means cluster (largest cluster first) for each Table 1 method, w/o and w/
    optimisation: a flat histogram is a diverse one (entropy ln K)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    for ax, optimised in zip(axes, (False, True)):
        rows = [r for r in table1["rows"] if r["optimised"] == optimised and r["mean_cluster_sizes"]]
        width = 0.8 / max(len(rows), 1)
        for i, (row, colour) in enumerate(zip(rows, COLOURS[1:])):
            shares = np.asarray(row["mean_cluster_sizes"])
            ax.bar(np.arange(1, len(shares) + 1) + (i - (len(rows) - 1) / 2) * width, shares, width, color=colour,
                   label=row["method"])
        if rows:
            k = max(len(r["mean_cluster_sizes"]) for r in rows)
            ax.axhline(1.0 / k, color="k", ls="--", lw=0.8, label=f"uniform (1/{k})")
            ax.set_xticks(np.arange(1, k + 1, max(1, k // 10)))
        ax.set_title(f"anchors (θ, t, φ), {'w/' if optimised else 'w/o'} optimisation", fontsize=9)
        ax.set_xlabel("cluster rank (largest first)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("share of anchors")
    return save_figure(fig, path)


def plot_penetration(trace: dict[str, Any], path: str | Path) -> Path:
    """Per-frame deepest penetration (m) of one motion per completion method, before and after optimisation."""
    plt = _pyplot()
    methods = [m for m in trace if m != "room_id"]
    fig, axes = plt.subplots(len(methods), 1, figsize=(9, 2.2 * len(methods)), sharex=True, squeeze=False)
    for ax, m in zip(axes[:, 0], methods):
        ax.plot(np.asarray(trace[m]["wo"]) * 100, color="tab:red", lw=1.0, label="w/o optimisation")
        ax.plot(np.asarray(trace[m]["w"]) * 100, color="tab:green", lw=1.0, label="w/ optimisation")
        ax.set_ylabel("cm")
        ax.set_title(f"{m}: deepest body vertex inside the scene per frame ({trace['room_id']})", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("frame (30 fps)")
    return save_figure(fig, path)
