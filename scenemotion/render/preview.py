"""Preview PNG of one synthesized sample: top view of the room with the path, pelvis track and body
footprints, and a strip of side views of the body at each anchor with the nearby scene.

Last step of the pipeline (outputs), next to the animated .glb (`scenemotion.render.glb`). Drawn with
matplotlib (Agg) on the shared top-down map (`scenemotion.render.topdown.room_axes`), written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenemotion.errors import BodyInputError, ConfigError
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.render.glb import vertex_normals
from scenemotion.render.topdown import ACTION_COLORS, room_axes, save_figure

BODY_RGB = np.array([0.85, 0.45, 0.25])
#: side views show this much around the pelvis: ± half width sideways, floor − 0.1 m to floor + height
SIDE_HALF_WIDTH_M = 1.1
SIDE_HEIGHT_M = 2.1
#: side views draw the scene points within this distance of the pelvis in depth whose surface is seen
#: edge-on (|normal · view| below SIDE_EDGE_ON_COS): a section through the floor, seat or bed by the
#: body, without walls that face the camera
SIDE_DEPTH_M = 0.35
SIDE_EDGE_ON_COS = 0.7
FOOTPRINT_EVERY_S = 0.5
MAX_PANELS_PER_ROW = 4


def near_surface_points(scene: PreprocessedScene, band_voxels: float = 0.75) -> tuple[np.ndarray, np.ndarray]:
    """World positions `(M, 3)` of the SDF samples within `band_voxels` voxels of a surface, and the unit
    SDF gradient `(M, 3)` there (the surface normal)."""
    sdf = scene.sdf
    ijk = np.argwhere(np.abs(sdf.values) < band_voxels * sdf.spec.voxel_m)
    points = sdf.spec.origin + sdf.spec.voxel_m * ijk
    _, grad = sdf.query_with_gradient(points)
    return points, grad / np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-12)


def _check(transl: np.ndarray, vertices: np.ndarray, faces: np.ndarray, path_xy: np.ndarray,
           anchor_frames: np.ndarray, actions: Sequence[str], fps: float) -> None:
    if vertices.ndim != 3 or vertices.shape[-1] != 3 or len(vertices) == 0:
        raise BodyInputError(f"vertices must be (T, V, 3) world metres, got {vertices.shape}")
    if transl.shape != (len(vertices), 3):
        raise BodyInputError(f"transl must be (T, 3) = ({len(vertices)}, 3) pelvis positions, got {transl.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= vertices.shape[1]:
        raise BodyInputError(f"faces must be (F, 3) indices into the {vertices.shape[1]} vertices, got {faces.shape}")
    if path_xy.ndim != 2 or path_xy.shape[1] < 2:
        raise BodyInputError(f"path_xy must be (P, 2) world metres, got {path_xy.shape}")
    if len(anchor_frames) != len(actions):
        raise ConfigError(f"{len(anchor_frames)} anchor_frames but {len(actions)} actions: give one action per anchor")
    if len(anchor_frames) and (anchor_frames.min() < 0 or anchor_frames.max() >= len(vertices)):
        raise ConfigError(f"anchor_frames must lie in 0..{len(vertices) - 1}, got {anchor_frames.tolist()}")
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps={fps}: must be a positive number of frames per second")


def _hull(xy: np.ndarray) -> np.ndarray:
    """Convex hull polygon `(H, 2)` of points `(N, 2)`."""
    from scipy.spatial import ConvexHull

    return xy[ConvexHull(xy).vertices]


def _view_axes(global_orient: np.ndarray | None, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal view direction d and screen-right u (both (3,)): from the body's right side (it faces
    right on screen) when the orientation is known, else looking along world +y (screen x = world x)."""
    if global_orient is not None:
        import torch

        from scenemotion.body.pose_code import sixd_to_rotmat

        rot = sixd_to_rotmat(torch.as_tensor(global_orient[frame], dtype=torch.float64)[None])[0].numpy()
        left = np.array([rot[0, 0], rot[1, 0], 0.0])
        if np.linalg.norm(left) > 1e-6:
            d = left / np.linalg.norm(left)
            return d, np.cross(d, [0.0, 0.0, 1.0])
    return np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])


def _side_view(ax: Any, verts: np.ndarray, faces: np.ndarray, pelvis: np.ndarray, d: np.ndarray, u: np.ndarray,
               floor_z: float, scene_pts: np.ndarray, scene_nrm: np.ndarray, rgb: np.ndarray) -> None:
    """Orthographic view of the body along `d`: back-face culled triangles painted far to near, Gouraud
    shaded by vertex normal, over the floor line and the scene points near the body's depth."""
    from matplotlib.collections import TriMesh
    from matplotlib.tri import Triangulation

    rel = verts - pelvis
    x, y, depth = rel @ u, verts[:, 2], rel @ d
    tri = verts[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    keep = np.flatnonzero(face_n @ d < 0)  # facing the camera, which looks along d
    keep = keep[np.argsort(-depth[faces[keep]].mean(axis=1), kind="stable")]
    light = -d + 0.6 * np.array([0.0, 0.0, 1.0]) + 0.3 * u
    shade = 0.3 + 0.7 * np.clip(vertex_normals(verts, faces) @ (light / np.linalg.norm(light)), 0.0, 1.0)
    colors = np.concatenate([np.clip(rgb[None] * shade[:, None], 0, 1), np.ones((len(verts), 1))], axis=1)
    mesh = TriMesh(Triangulation(x, y, triangles=faces[keep]), facecolors=colors, zorder=3)
    mesh.set_in_layout(False)
    ax.add_collection(mesh, autolim=False)
    if len(scene_pts):
        srel = scene_pts - pelvis
        sx, sd = srel @ u, srel @ d
        near = (np.abs(sd) < SIDE_DEPTH_M) & (np.abs(sx) < SIDE_HALF_WIDTH_M) \
            & (scene_pts[:, 2] > floor_z - 0.1) & (scene_pts[:, 2] < floor_z + SIDE_HEIGHT_M) \
            & (np.abs(scene_nrm @ d) < SIDE_EDGE_ON_COS)
        ax.scatter(sx[near], scene_pts[near, 2], s=1.0, color="0.6", linewidths=0, zorder=1)
    ax.axhline(floor_z, color="0.3", lw=0.8, zorder=2)
    ax.set_xlim(-SIDE_HALF_WIDTH_M, SIDE_HALF_WIDTH_M)
    ax.set_ylim(floor_z - 0.1, floor_z + SIDE_HEIGHT_M)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def write_preview(path: str | Path, scene: PreprocessedScene, path_xy: np.ndarray, transl: np.ndarray,
                  vertices: np.ndarray, faces: np.ndarray, anchor_frames: np.ndarray, actions: Sequence[str], *,
                  title: str = "", fps: float = 30.0, global_orient: np.ndarray | None = None) -> Path:
    """One PNG, written atomically. Top: the room's height map and walkable outline, the planned path
    `path_xy (P, 2)` (dashed), the pelvis track `transl (T, 3)` and the body's footprint (convex hull of
    `vertices (T, V, 3)` seen from above) every 0.5 s, coloured by time; anchors `anchor_frames (N,)`
    filled and labelled with `actions (N,)`. Below: one side view per anchor of the body mesh
    (`faces (F, 3)`) with the floor line and a section of the scene (near-surface SDF samples seen
    edge-on, within SIDE_DEPTH_M of the pelvis) as grey dots, seen from the body's right when
    `global_orient (T, 6)` is given, else along world +y. World metres; `fps` sets the 0.5 s spacing.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    transl, vertices = np.asarray(transl, dtype=np.float64), np.asarray(vertices, dtype=np.float64)
    faces, path_xy = np.asarray(faces, dtype=np.int64), np.asarray(path_xy, dtype=np.float64)
    anchor_frames = np.asarray(anchor_frames, dtype=np.int64).reshape(-1)
    actions = [str(a) for a in actions]
    _check(transl, vertices, faces, path_xy, anchor_frames, actions, fps)
    if global_orient is not None:
        global_orient = np.asarray(global_orient, dtype=np.float64)
        if global_orient.shape != (len(vertices), 6):
            raise BodyInputError(f"global_orient must be (T, 6) = ({len(vertices)}, 6) in 6D, "
                                 f"got {global_orient.shape}")
    n_frames, n_anchors = len(vertices), len(anchor_frames)

    fig, ax, _ = room_axes(scene)
    width, map_h = fig.get_size_inches()
    cols = min(max(n_anchors, 1), MAX_PANELS_PER_ROW)
    rows = math.ceil(n_anchors / cols) if n_anchors else 0
    row_h = min(width / cols, 2.6) * SIDE_HEIGHT_M / (2 * SIDE_HALF_WIDTH_M) + 0.35
    grid = fig.add_gridspec(1 + rows, cols, height_ratios=[map_h] + [row_h] * rows, hspace=0.25, wspace=0.05)
    ax.set_subplotspec(grid[0, :])
    fig.set_size_inches(width, map_h + rows * row_h)

    # top view: footprints every ~0.5 s, coloured by time; anchors filled in their action's colour
    cmap = plt.get_cmap("viridis")
    step = max(1, int(round(FOOTPRINT_EVERY_S * fps)))
    shown = np.arange(0, n_frames, step)
    outlines = [np.vstack([hull, hull[:1]]) for hull in (_hull(vertices[k, :, :2]) for k in shown)]
    footprints = LineCollection(outlines, colors=cmap(shown / max(n_frames - 1, 1)), linewidths=0.6, alpha=0.8,
                                zorder=3)  # one artist for all of them: a patch each cost 0.08 s per preview
    ax.add_collection(footprints, autolim=False)
    ax.plot(transl[:, 0], transl[:, 1], color="tab:blue", lw=1.2, label="pelvis", zorder=4)
    ax.plot(path_xy[:, 0], path_xy[:, 1], "k--", lw=1.0, label="planned path", zorder=4)
    ax.scatter(*transl[0, :2], marker="o", s=30, color="tab:blue", zorder=6)
    for i, (f, action) in enumerate(zip(anchor_frames, actions)):
        hull = _hull(vertices[f, :, :2])
        color = ACTION_COLORS.get(action, "black")
        ax.fill(hull[:, 0], hull[:, 1], facecolor=color, edgecolor=color, alpha=0.45, lw=1.0, zorder=5)
        ax.annotate(f"{i}: {action}", xy=hull.max(axis=0), fontsize=8, color=color, zorder=7,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or f"{n_frames} frames at {fps:g} fps; footprints every {step / fps:.2g} s "
                 "(colour: time), anchors filled", fontsize=9)

    # side views at each anchor
    scene_pts, scene_nrm = near_surface_points(scene) if n_anchors else (np.zeros((0, 3)), np.zeros((0, 3)))
    floor_z = float(scene.floor.floor_z)
    for i, (f, action) in enumerate(zip(anchor_frames, actions)):
        side = fig.add_subplot(grid[1 + i // cols, i % cols])
        d, u = _view_axes(global_orient, int(f))
        _side_view(side, vertices[f], faces, transl[f], d, u, floor_z, scene_pts, scene_nrm, BODY_RGB)
        side.set_title(f"{i}: {action}, t = {f / fps:.1f} s", fontsize=8, color=ACTION_COLORS.get(action, "black"))
    return save_figure(fig, path)
