"""Is the body held up by something? Floating frames, the largest vertex jump, and the support of a pose at
an anchor (docs/design.md, "Metrics"). Pure numpy on body vertices and the scene's SDF at them.

- floating frame: no body vertex within `FLOATING_M` (3 cm) of any surface — a person always touches
  the floor, a seat or a bed.
- unsupported frame: no vertex that can carry the body (all but the hands) within `FLOATING_M` of a surface that
  lies under it (the SDF grows by `BELOW_DROP_M` over `BELOW_PROBE_M` straight up: a floor, a seat, a bed's
  top — not a bed's side or a wall; read upwards, since a thin slab's SDF on a 5 cm grid barely falls into
  it). Another question than floating: a body squatting beside a bed with its feet 8 cm up and one pressed to
  the bed's side touches the bed, but nothing holds it.
- largest vertex move: the largest distance one vertex travels between two consecutive frames (a flip
  or a snap shows as tens of centimetres).
- limb support at an anchor: each limb end that should rest on something (lying: feet, hands, head and
  trunk; sitting: buttocks and feet; standing: feet) is as far from it as its nearest vertex is from
  the scene — or from the part of the body it may rest on instead (a hand on the chest, a foot on the
  other leg, the head on an arm). A limb end more than `RESTING_M` (10 cm) up rests on nothing: a leg
  raised 45° off a bed, an arm in the air.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

FLOATING_M = 0.03
RESTING_M = 0.10
#: a surface lies under a point when the SDF grows by at least `BELOW_DROP_M` over `BELOW_PROBE_M` straight up
#: (its normal within about 48° of straight up)
BELOW_PROBE_M = 0.03
BELOW_DROP_M = 0.02


def floating_per_frame(sdf: np.ndarray, threshold_m: float = FLOATING_M) -> np.ndarray:
    """(T,) bool: frames whose every vertex is more than `threshold_m` from the scene (`sdf (T, V)`)."""
    return np.abs(np.asarray(sdf)).min(axis=1) > threshold_m


def floating_frames(sdf: np.ndarray, threshold_m: float = FLOATING_M) -> float:
    """Share of frames (0–1) in which the body touches nothing (`floating_per_frame`); 0 for no frames."""
    per = floating_per_frame(sdf, threshold_m)
    return float(per.mean()) if len(per) else 0.0


def held_from_below(sdf: np.ndarray, sdf_above: np.ndarray, threshold_m: float = FLOATING_M) -> np.ndarray:
    """`(...)` bool: vertices within `threshold_m` of a surface that lies under them, from the SDF at each vertex
    (`sdf`) and `BELOW_PROBE_M` straight above it (`sdf_above`, same shape)."""
    sdf, sdf_above = np.asarray(sdf), np.asarray(sdf_above)
    return (sdf <= threshold_m) & (sdf_above >= sdf + BELOW_DROP_M)


def unsupported_per_frame(held: np.ndarray, carriers: np.ndarray) -> np.ndarray:
    """(T,) bool: frames in which no carrying vertex (`carriers (V,)` bool) is held from below (`held (T, V)`,
    `held_from_below`)."""
    return ~np.asarray(held)[:, np.asarray(carriers, bool)].any(axis=1)


def unsupported_frames(held: np.ndarray, carriers: np.ndarray) -> float:
    """Share of frames (0–1) in which nothing holds the body up (`unsupported_per_frame`); 0 for no frames."""
    per = unsupported_per_frame(held, carriers)
    return float(per.mean()) if len(per) else 0.0


def largest_vertex_move_m(vertices: np.ndarray) -> float:
    """The largest distance (m) a vertex moves between two consecutive frames of `vertices (T, V, 3)`."""
    v = np.asarray(vertices)
    if len(v) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(v, axis=0), axis=-1).max())


def limb_support(vertices: np.ndarray, sdf: np.ndarray,
                 ends: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, float | str]:
    """Support of one pose `vertices (V, 3)` (scene SDF `sdf (V,)` at them): per limb end of `ends` (name ->
    (its vertex ids, the body vertex ids it may rest on instead of the scene)), how far its nearest vertex
    is from something to rest on; `lifted_m` the largest of those, `lifted_part` its name and `resting`
    the share of ends within `RESTING_M`."""
    v = np.asarray(vertices, np.float64)
    d = np.asarray(sdf, np.float64)
    gap = {}
    for name, (ids, rest_on) in ends.items():
        ids = np.asarray(ids, np.int64)
        if not len(ids):
            continue
        here = d[ids]
        if len(rest_on):
            here = np.minimum(here, cKDTree(v[np.asarray(rest_on, np.int64)]).query(v[ids])[0])
        gap[name] = max(float(here.min()), 0.0)
    if not gap:
        return {"lifted_m": 0.0, "lifted_part": "", "resting": 1.0}
    worst = max(gap, key=gap.get)
    return {"lifted_m": gap[worst], "lifted_part": worst,
            "resting": float(np.mean([g <= RESTING_M for g in gap.values()]))}
