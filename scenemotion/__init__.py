"""scenemotion: diverse, natural, scene-aware human motion in 3D indoor scenes.

The library is usable on its own (no Prefect): load and preprocess a scene with
`scenemotion.geometry`, build rooms with `scenemotion.datasets.rooms`.
"""

__version__ = "0.1.0"
