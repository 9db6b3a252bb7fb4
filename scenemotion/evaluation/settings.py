"""`EvalSettings`: how much `scenemotion evaluate` samples per table, and the pipeline config it evaluates.

Counts are per room (one room is the unit of fan-out), so the pooled numbers over R rooms rest on R
times these. The defaults follow the paper's protocol where it gives one (100 poses per action, 50 paths
per method, 10 motions per anchor pair, 100 anchor pairs over the two corpus test rooms) and fit in
30 minutes on the 2-core development machine; `EvalSettings.quick()` is a smoke run for CI.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from scenemotion.config import MotionOptimConfig, PopulateConfig, _Config
from scenemotion.errors import ConfigError

#: the tables `evaluate_room` can measure: Table 1, Table 2, Table 3 with the supplement's physical table, and
#: plausibility (whole populate sequences: reachability, furniture, support, floating, gait)
TABLES: tuple[str, ...] = ("anchors", "paths", "motion", "plausibility")


@dataclass(frozen=True)
class EvalSettings(_Config):
    """What the evaluation samples, per room, and the pipeline config whose models it evaluates."""

    tables: tuple[str, ...] = TABLES  #: which tables to measure
    anchor_actions: tuple[str, ...] = ("sit", "lie", "stand", "squat")  #: Table 1: one anchor set per action
    anchors_per_action: int = 100  #: Table 1: poses per action (paper: 100)
    kmeans_k: int = 20  #: Table 1: K of the K-means (paper: 20)
    kmeans_restarts: int = 10  #: Table 1: K-means restarts (lowest inertia wins)
    path_pairs: int = 4  #: Table 2: start/goal pairs per room (the corpus' walks between them where it has them)
    paths_per_pair: int = 50  #: Table 2: paths per method and pair (paper: 50)
    motion_pairs: int = 50  #: Table 3: anchor pairs per room (paper: 100 in all)
    motions_per_pair: int = 10  #: Table 3: motions per anchor pair (paper: 10)
    opt_pairs: int = 2  #: Table 3: the first N pairs of a room are also optimised (w/ OPT columns)
    apd_frames: int = 60  #: Table 3: each motion is resampled to this many frames for APD
    plausibility_actions: tuple[str, ...] = ("sit", "lie", "stand")  #: plausibility: the sequence populated ...
    plausibility_seeds: int = 5  #: ... once per seed (seed, seed + 1, ...), one sample each
    seed: int = 0
    pipeline: PopulateConfig = PopulateConfig()  #: the stages, variants and checkpoints evaluated

    def __post_init__(self) -> None:
        unknown = [t for t in self.tables if t not in TABLES]
        if unknown or not self.tables:
            raise ConfigError(f"EvalSettings.tables={self.tables!r}: choose among {', '.join(TABLES)}")
        for name in ("anchors_per_action", "kmeans_k", "kmeans_restarts", "path_pairs", "paths_per_pair",
                     "motion_pairs", "apd_frames", "plausibility_seeds"):
            if getattr(self, name) < 1:
                raise ConfigError(f"EvalSettings.{name}={getattr(self, name)!r}: must be >= 1")
        if self.motions_per_pair < 2:
            raise ConfigError(f"EvalSettings.motions_per_pair={self.motions_per_pair}: APD compares motions of "
                              "one anchor pair, so at least 2")
        if not 0 <= self.opt_pairs <= self.motion_pairs:
            raise ConfigError(f"EvalSettings.opt_pairs={self.opt_pairs}: between 0 and motion_pairs "
                              f"({self.motion_pairs})")

    @classmethod
    def quick(cls, **changes: object) -> "EvalSettings":
        """A smoke run (CI): a few samples per table and 10 optimiser iterations; the numbers are not firm."""
        base = cls(anchors_per_action=6, kmeans_k=4, kmeans_restarts=2, path_pairs=1, paths_per_pair=4,
                   motion_pairs=2, motions_per_pair=2, opt_pairs=1, apd_frames=20, plausibility_seeds=1,
                   pipeline=PopulateConfig(optim=MotionOptimConfig(iterations=10)))
        return dataclasses.replace(base, **changes)

    def with_samples(self, n: int) -> "EvalSettings":
        """The same settings with `n` samples per condition in every table: anchors per action, paths per
        start/goal pair and motions per anchor pair."""
        return dataclasses.replace(self, anchors_per_action=n, paths_per_pair=n, motions_per_pair=n)

    def with_checkpoints(self, checkpoint_dir: str) -> "EvalSettings":
        """The same settings evaluating the checkpoints in `checkpoint_dir`."""
        return dataclasses.replace(self, pipeline=self.pipeline.with_checkpoints(checkpoint_dir))


DEFAULT_EVAL = EvalSettings()
