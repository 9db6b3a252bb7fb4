"""Inputs to learn from and to work on: procedural furnished rooms, furniture libraries, motion corpora;
and `load(folder, window=...)`, scenemotion's own outputs as a torch Dataset of motion windows
(`datasets.training`, imported on first use so that `import scenemotion.datasets` stays light)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only
    from scenemotion.datasets.training import MotionWindows, load, scene_split

__all__ = ["load", "scene_split", "MotionWindows"]


def __getattr__(name: str) -> Any:
    """`load`, `scene_split` and `MotionWindows` from `datasets.training`, imported when first asked for."""
    if name in __all__:
        from scenemotion.datasets import training

        return getattr(training, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
