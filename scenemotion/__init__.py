"""scenemotion: diverse, natural, scene-aware human motion in 3D indoor scenes.

The library is usable on its own (no Prefect): `scenemotion.populate(scene, actions, n_samples, seed)`
runs the whole pipeline on a room mesh; `scenemotion.geometry`, `.anchors`, `.planning`, `.completion`
and `.optimize` are its stages.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"


def populate(*args: Any, **kwargs: Any) -> Any:
    """`scenemotion.pipeline.populate.populate`: fill a scene with people doing an action sequence
    (imported on first use, so `import scenemotion` stays light)."""
    from scenemotion.pipeline.populate import populate as _populate

    return _populate(*args, **kwargs)
