"""One real `populate` output shared by the frame-table and training-reader tests: the shipped bedroom,
sit then stand, 2 samples, without motion optimisation, preview or GLB (what those tests read is the
frame table, motion.npz and report.json). Made once per test session under pytest's base temp folder."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from scenemotion.config import DEFAULT_POPULATE, PopulateConfig

ROOM = Path(__file__).resolve().parents[1] / "data" / "scenes" / "bedroom_0.ply"
ACTIONS = ("sit", "stand")
SEED = 3
CONFIG: PopulateConfig = DEFAULT_POPULATE.replace(optimize=False, preview=False, glb=False)


@dataclass(frozen=True)
class Populated:
    """A finished populate output (read-only for tests: copy it to change it) and its scene cache."""

    out: Path
    cache: Path
    scene_id: str = "bedroom_0"
    sequence_id: str = f"{'-'.join(ACTIONS)}_seed{SEED}"

    def npz(self, sample: int) -> dict[str, np.ndarray]:
        """The arrays of one sample's motion.npz."""
        with np.load(self.out / self.scene_id / self.sequence_id / f"sample_{sample}" / "motion.npz") as z:
            return {k: z[k] for k in z.files}

    def report_samples(self) -> list[dict]:
        """The merged report's sample entries of the scene."""
        return json.loads((self.out / "report.json").read_text())["scenes"][self.scene_id]["samples"]


def populated(tmp_path_factory: pytest.TempPathFactory) -> Populated:
    """The session's bedroom output, made on first use (a marker file says it is complete)."""
    base = tmp_path_factory.getbasetemp() / "populated_bedroom"
    done = base / "done"
    if not done.exists():
        import scenemotion

        scenemotion.populate(ROOM, ACTIONS, 2, SEED, CONFIG, out=base / "out", cache_root=str(base / "cache"))
        done.touch()
    return Populated(base / "out", base / "cache")
