"""Target furniture of an anchor: `sit@armchair`, `lie@bed`, `sit@chair_2`. A target is a label of the
scene's semantics sidecar (bed, sofa, chair, …) or a piece of its furniture layout (`<scene>.furniture.json`:
an item's id, catalog model name or label); it restricts where the anchor's contact point may go to the
columns under that furniture. An unknown target is an error listing the targets the room has."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from scenemotion.errors import ConfigError
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.io.layout import load_furniture

#: an anchor's target may reach this far past its furniture's footprint (the contact point at a seat's edge)
TARGET_MARGIN_M = 0.1


def split_target(token: str) -> tuple[str, str | None]:
    """"sit@armchair" → ("sit", "armchair"); "stand" → ("stand", None)."""
    action, _, target = str(token).strip().partition("@")
    return action.strip(), (target.strip() or None)


def _furniture_of(scene_path: str | Path | None) -> list[dict]:
    if scene_path is None:
        return []
    path = Path(scene_path)
    layout = path.with_name(path.stem + ".furniture.json")
    if not layout.is_file():
        return []
    return [{"id": i.id, "name": i.name, "catalog_id": i.catalog_id, "label": i.label, "footprint": i.footprint}
            for i in load_furniture(layout).items]


def available_targets(scene: PreprocessedScene, scene_path: str | Path | None = None) -> list[str]:
    """Every target name the scene knows: its semantic labels and its furniture items."""
    names = set(scene.label_names.values()) - {"floor", "wall"}
    for item in _furniture_of(scene_path):
        names.update(str(item[k]) for k in ("id", "name", "catalog_id", "label") if item.get(k))
    return sorted(names)


def target_cells(scene: PreprocessedScene, target: str, scene_path: str | Path | None = None) -> np.ndarray:
    """(nx, ny) bool: the columns of `target` (module docstring); ConfigError naming the targets the room has
    when it matches nothing."""
    floor = scene.floor
    mask = np.zeros(floor.walkable.shape, dtype=bool)
    items = [i for i in _furniture_of(scene_path) if target in (str(i["id"]), i["name"], i["catalog_id"], i["label"])]
    if items:
        import shapely

        xy = floor.center_of(np.stack(np.indices(mask.shape), -1).reshape(-1, 2))
        for item in items:
            poly = shapely.Polygon(item["footprint"]).buffer(TARGET_MARGIN_M)
            mask |= shapely.contains_xy(poly, xy[:, 0], xy[:, 1]).reshape(mask.shape)
    ids = [k for k, v in scene.label_names.items() if v == target]
    if ids and scene.labels is not None:
        spec = scene.sdf.spec
        top = np.where(np.isfinite(floor.surface_z), floor.surface_z, floor.floor_z) - 0.02
        k = np.clip(np.rint((top - spec.origin[2]) / spec.voxel_m).astype(np.int64), 0, spec.shape[2] - 1)
        ii, jj = np.indices(k.shape)
        mask |= np.isin(scene.labels[ii, jj, k], ids) & np.isfinite(floor.surface_z)
    if not mask.any():
        known = available_targets(scene, scene_path)
        raise ConfigError(f"target {target!r}: the room has no such furniture; its targets are "
                          f"{', '.join(known) if known else 'none (no semantics sidecar or furniture layout)'}")
    return mask


def resolve_targets(scene: PreprocessedScene, tokens: Sequence[str],
                    scene_path: str | Path | None = None) -> tuple[tuple[str, ...], list[np.ndarray | None]]:
    """The plain actions of `tokens` and, per action, its target's columns (None: anywhere)."""
    actions, masks = [], []
    for token in tokens:
        action, target = split_target(token)
        actions.append(action)
        masks.append(None if target is None else target_cells(scene, target, scene_path))
    return tuple(actions), masks
