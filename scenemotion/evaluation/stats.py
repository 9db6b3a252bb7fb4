"""Pooled statistics that add up exactly over rooms: Gaussian running sums (FD), physical-plausibility sums,
stage timings. Each room's part holds these; `aggregate` adds the parts, so R rooms give the same numbers
as one pass over all their samples.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from scenemotion.metrics import contact_per_frame, frechet_distance, non_collision_per_frame, outside_room_per_frame
from scenemotion.metrics.physical import CONTACT_THRESHOLD_M


class RunningGaussian:
    """Running sums of feature rows (N, F) → mean (F,) and unbiased covariance (F, F), without keeping rows."""

    def __init__(self, n: int = 0, s1: np.ndarray | None = None, s2: np.ndarray | None = None) -> None:
        self.n, self.s1, self.s2 = int(n), s1, s2

    def add(self, x: np.ndarray) -> None:
        """Add feature rows `x (N, F)`."""
        x = np.asarray(x, np.float64)
        if self.s1 is None:
            self.s1, self.s2 = np.zeros(x.shape[1]), np.zeros((x.shape[1], x.shape[1]))
        self.n += len(x)
        self.s1 += x.sum(0)
        self.s2 += x.T @ x

    def merge(self, other: "RunningGaussian") -> None:
        """Add another set of sums (another room's)."""
        if other.s1 is None:
            return
        if self.s1 is None:
            self.s1, self.s2 = np.zeros_like(other.s1), np.zeros_like(other.s2)
        self.n += other.n
        self.s1 += other.s1
        self.s2 += other.s2

    def fit(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean (F,), unbiased covariance (F, F)); needs n >= 2."""
        mu = self.s1 / self.n
        cov = (self.s2 - self.n * np.outer(mu, mu)) / (self.n - 1)
        return mu, (cov + cov.T) / 2

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The sums as npz members `<prefix>/n`, `/s1`, `/s2` (none while empty)."""
        if self.s1 is None:
            return {}
        return {f"{prefix}/n": np.int64(self.n), f"{prefix}/s1": self.s1, f"{prefix}/s2": self.s2}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str) -> "RunningGaussian":
        if f"{prefix}/n" not in arrays:
            return cls()
        return cls(int(arrays[f"{prefix}/n"]), np.array(arrays[f"{prefix}/s1"]), np.array(arrays[f"{prefix}/s2"]))


def fd_between(a: RunningGaussian, b: RunningGaussian) -> float | None:
    """Squared Fréchet distance of the two Gaussian fits; None when either has fewer than 2 rows."""
    return frechet_distance(*a.fit(), *b.fit()) if a.n > 1 and b.n > 1 else None


@dataclass
class PhysicalSums:
    """Physical-plausibility sums pooled over frames (non-collision, both contacts, penetration) and the
    foot skate of each motion."""

    frames: int = 0
    motions: int = 0
    non_collision: float = 0.0
    contact: float = 0.0
    contact_2cm: float = 0.0
    penetration_m: float = 0.0
    outside_room: float = 0.0  #: frames with a vertex outside the room (behind a wall, under the floor)
    skate_mps: list[float] = field(default_factory=list)

    def add(self, sdf: np.ndarray, skate_mps: float | None, regions: np.ndarray | None = None) -> None:
        """One motion: `sdf (T, V)` scene SDF at every body vertex of each frame, its foot skate (m/s), and the
        room region of every vertex (`regions (T, V)`, `geometry.room` codes) when known."""
        self.frames += len(sdf)
        self.motions += 1
        if regions is not None:
            self.outside_room += float(outside_room_per_frame(regions, sdf).sum())
        self.non_collision += float(non_collision_per_frame(sdf).sum())
        self.contact += float(contact_per_frame(sdf).sum())
        self.contact_2cm += float(contact_per_frame(sdf, CONTACT_THRESHOLD_M).sum())
        self.penetration_m += float(np.clip(-sdf, 0, None).mean(1).sum())
        if skate_mps is not None:
            self.skate_mps.append(float(skate_mps))

    def to_json(self) -> dict[str, Any]:
        return {"frames": self.frames, "motions": self.motions, "non_collision": self.non_collision,
                "contact": self.contact, "contact_2cm": self.contact_2cm, "penetration_m": self.penetration_m,
                "outside_room": self.outside_room, "skate_mps": list(self.skate_mps)}

    @classmethod
    def total(cls, parts: Iterable[Mapping[str, Any]]) -> "PhysicalSums":
        """The sum of several `to_json()` dicts."""
        out = cls()
        for p in parts:
            out.frames += p["frames"]
            out.motions += p["motions"]
            out.non_collision += p["non_collision"]
            out.contact += p["contact"]
            out.contact_2cm += p["contact_2cm"]
            out.penetration_m += p["penetration_m"]
            out.outside_room += p.get("outside_room", 0.0)
            out.skate_mps += list(p["skate_mps"])
        return out

    def values(self) -> dict[str, float | None]:
        """Pooled rates (fractions, not %), mean penetration (m) and mean foot skate (m/s); None when empty."""
        if self.frames == 0:
            return {k: None for k in ("non_collision", "contact", "contact_2cm", "penetration_m", "outside_room",
                                      "skate_mps")}
        n = self.frames
        return {"non_collision": self.non_collision / n, "contact": self.contact / n,
                "contact_2cm": self.contact_2cm / n, "penetration_m": self.penetration_m / n,
                "outside_room": self.outside_room / n,
                "skate_mps": float(np.mean(self.skate_mps)) if self.skate_mps else None}


class StageTimer:
    """Seconds and unit counts per stage (`anchors`: per anchor, `planning`: per path, …), JSON-able."""

    def __init__(self) -> None:
        self.stages: dict[str, dict[str, Any]] = {}

    def add(self, stage: str, t0: float, units: float, unit: str) -> float:
        """Charge the time since `t0` and `units` units to `stage`; returns now (the next t0)."""
        now = time.perf_counter()
        self.charge(stage, now - t0, units, unit)
        return now

    def charge(self, stage: str, seconds: float, units: float, unit: str) -> None:
        """Charge measured `seconds` (e.g. a stage's own timings) and `units` to `stage`."""
        s = self.stages.setdefault(stage, {"s": 0.0, "units": 0, "unit": unit})
        s["s"] += float(seconds)
        s["units"] += units

    @staticmethod
    def total(parts: Iterable[Mapping[str, Mapping[str, Any]]]) -> dict[str, dict[str, Any]]:
        """Stage sums of several timers' `stages`, with ms per unit."""
        out: dict[str, dict[str, Any]] = {}
        for stages in parts:
            for name, s in stages.items():
                o = out.setdefault(name, {"s": 0.0, "units": 0, "unit": s["unit"]})
                o["s"] += s["s"]
                o["units"] += s["units"]
        for o in out.values():
            o["ms_per_unit"] = 1e3 * o["s"] / o["units"] if o["units"] else None
        return out
