"""Table 2 on one room: path diversity (STD of the distance to the standard-A* path at 1/6 … 5/6 of arc length)
for standard A*, random noise, shared noise and the Neural Mapper, with the naturalness proxy that stands in
for the paper's user study: turning per metre, clearance, length over standard A*, distance to the human path.

Start/goal pairs: the ends of the room's human walks (corpus walk runs of at least 2 m) where the room has
human motion, else far-apart cells of its largest walkable region drawn with the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from scenemotion.errors import UnreachableError
from scenemotion.evaluation.rooms import LoadedRoom, corpus_runs
from scenemotion.evaluation.settings import EvalSettings
from scenemotion.ids import derive_seed
from scenemotion.io.corpus import Corpus
from scenemotion.metrics import (
    distances_at_fractions,
    floor_clearance,
    length_ratio,
    mean_clearance,
    mean_distance_to_path,
    path_diversity,
    path_length_m,
    turning_deg_per_m,
)
from scenemotion.planning.plan import Planner

NATURALNESS = ("turning_deg_per_m", "clearance_m", "length_ratio", "to_human_m")


@dataclass(frozen=True)
class PathMethod:
    """One Table 2 row: a planning method, its λ and Neural Mapper checkpoint (None: the pipeline's own)."""

    label: str
    method: str  #: standard | random | shared | neural
    lam: float | None = None
    checkpoint_dir: str | None = None


def default_methods(settings: EvalSettings) -> list[PathMethod]:
    """The paper's rows at the pipeline's λ: standard A*, random noise, shared noise, Neural Mapper."""
    lam = settings.pipeline.plan.lam
    return [PathMethod("Standard A*", "standard"), PathMethod(f"Random noise (λ = {lam:g})", "random"),
            PathMethod(f"Shared noise (λ = {lam:g})", "shared"), PathMethod(f"Neural Mapper (λ = {lam:g})", "neural")]


def query_pairs(walkable: np.ndarray, n: int, seed: int, min_cells: int = 40) -> list[tuple[tuple, tuple]]:
    """`n` (start, goal) cells of the largest 8-connected walkable region, at least `min_cells` apart on an axis
    (fewer when the region is smaller than that)."""
    from scipy import ndimage

    labels, count = ndimage.label(walkable, structure=np.ones((3, 3)))
    if count == 0:
        return []
    big = np.bincount(labels.ravel())[1:].argmax() + 1
    cells = np.argwhere(labels == big)
    min_cells = min(min_cells, int(np.ptp(cells, axis=0).max()))
    rng = np.random.default_rng(seed)
    out: list[tuple[tuple, tuple]] = []
    while len(out) < n and min_cells > 0:
        a, b = cells[rng.integers(len(cells), size=2)]
        if np.abs(a - b).max() >= min_cells:
            out.append((tuple(int(v) for v in a), tuple(int(v) for v in b)))
    return out


def human_paths(reference: Corpus, min_len_m: float = 2.0) -> list[np.ndarray]:
    """Contiguous walk runs (P, 2) of a room's corpus frames, pelvis x, y, each at least `min_len_m` long."""
    walks = reference.select(reference.action == "walk")
    runs = [walks.transl[r, :2].astype(np.float64) for r in corpus_runs(walks)]
    return [xy for xy in runs if len(xy) > 1 and path_length_m(xy) >= min_len_m]


def _ends(room: LoadedRoom, settings: EvalSettings) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """(start xy, goal xy, human path or None) per start/goal pair."""
    if room.reference is not None:
        humans = human_paths(room.reference)
        if humans:
            return [(h[0], h[-1], h) for h in humans[:settings.path_pairs]]
    floor = room.scene.floor
    cells = query_pairs(floor.walkable, settings.path_pairs, derive_seed("table2/pairs", settings.seed,
                                                                           room.spec.room_id), min_cells=50)
    return [(floor.center_of(np.array(a)), floor.center_of(np.array(b)), None) for a, b in cells]


def _planners(room: LoadedRoom, settings: EvalSettings, methods: Sequence[PathMethod]) -> dict[tuple, Planner]:
    """One planner per (λ, checkpoint); the room's own for the pipeline's settings."""
    out: dict[tuple, Planner] = {(None, None): room.planner}
    for m in methods:
        key = (m.lam, m.checkpoint_dir)
        if key not in out:
            cfg = settings.pipeline.plan.replace(**({"lam": m.lam} if m.lam is not None else {}),
                                                 **({"checkpoint_dir": m.checkpoint_dir} if m.checkpoint_dir else {}))
            out[key] = Planner(room.scene, cfg, mapper=None if m.checkpoint_dir else room.models.mapper)
    return out


def path_table_room(room: LoadedRoom, settings: EvalSettings,
                    methods: Sequence[PathMethod] | None = None) -> dict[str, Any]:
    """Table 2 values of one room: per method and pair the STD at the fractions and the naturalness proxy;
    per pair the human path's own numbers; `overlay` (arrays, for the plot): the first pair's paths."""
    methods = list(methods) if methods is not None else default_methods(settings)
    planners = _planners(room, settings, methods)
    clearance = floor_clearance(room.scene.floor)
    rows: dict[str, dict[str, list]] = {m.label: {"std": [], "distinct": [], **{k: [] for k in NATURALNESS}}
                                        for m in methods}
    human: dict[str, list] = {"distance": [], **{k: [] for k in NATURALNESS[:3]}}
    overlay: dict[str, Any] = {}
    skipped = []
    for i, (a, b, h) in enumerate(_ends(room, settings)):
        try:
            ref = room.planner.plan(a, b, 1, 0, "standard")[0].xy
            sampled = {m.label: planners[m.lam, m.checkpoint_dir].plan(
                a, b, settings.paths_per_pair, derive_seed("table2/paths", settings.seed, room.spec.room_id, i),
                m.method) for m in methods}
        except UnreachableError as exc:
            skipped.append(f"pair {i}: {exc}")
            continue
        if h is not None:
            human["distance"].append(distances_at_fractions([h], ref)[0].tolist())
            human["turning_deg_per_m"].append(turning_deg_per_m(h))
            human["clearance_m"].append(mean_clearance(h, clearance))
            human["length_ratio"].append(length_ratio(h, ref))
        for label, paths in sampled.items():
            xy = [p.xy for p in paths]
            r = rows[label]
            r["std"].append(path_diversity(xy, ref).tolist())
            r["distinct"].append(len({p.cells.tobytes() for p in paths}))
            r["turning_deg_per_m"].append(float(np.mean([turning_deg_per_m(p) for p in xy])))
            r["clearance_m"].append(float(np.mean([mean_clearance(p, clearance) for p in xy])))
            r["length_ratio"].append(float(np.mean([length_ratio(p, ref) for p in xy])))
            if h is not None:
                r["to_human_m"].append(float(np.mean([mean_distance_to_path(p, h) for p in xy])))
        if not overlay:
            overlay = {"reference": ref, "human": h,
                       "paths": {label: [p.xy for p in ps] for label, ps in sampled.items()}}
    return {"room_id": room.spec.room_id, "methods": [[m.label, m.method] for m in methods], "rows": rows,
            "human": human, "skipped": skipped, "overlay": overlay}


def pool(parts: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Table 2 over rooms: every value is the mean over all start/goal pairs of all rooms; None when empty."""
    parts = [p for p in parts if p]
    if not parts:
        return None
    mean = lambda values: float(np.mean(values)) if len(values) else None  # noqa: E731
    rows = []
    for label, planner in parts[0]["methods"]:
        r = {k: [v for p in parts for v in p["rows"][label][k]] for k in parts[0]["rows"][label]}
        rows.append({"method": label, "planner": planner, "std": np.mean(r["std"], 0).tolist() if r["std"] else None,
                     "distinct": mean(r["distinct"]), **{k: mean(r[k]) for k in NATURALNESS},
                     "pairs": len(r["std"])})
    hum = {k: [v for p in parts for v in p["human"][k]] for k in parts[0]["human"]}
    human = None
    if hum["distance"]:
        human = {"distance": np.mean(hum["distance"], 0).tolist(), **{k: mean(hum[k]) for k in NATURALNESS[:3]},
                 "pairs": len(hum["distance"])}
    return {"rows": rows, "human": human, "skipped": [s for p in parts for s in p["skipped"]]}
