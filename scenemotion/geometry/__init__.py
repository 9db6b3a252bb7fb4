"""Scene geometry: loading, SDF, floor and walkability maps, BPS features, and their preprocessing."""

from scenemotion.geometry.bps import BPSFeatures, basis_points, bps_encode
from scenemotion.geometry.floor import FloorMaps, detect_floor_z
from scenemotion.geometry.preprocess import preprocess_scene
from scenemotion.geometry.preprocessed import PreprocessedScene
from scenemotion.geometry.scene import Scene, Semantics, load_scene, scene_digest
from scenemotion.geometry.sdf import GridSpec, SDFGrid, compute_sdf

__all__ = [
    "BPSFeatures", "FloorMaps", "GridSpec", "PreprocessedScene", "SDFGrid", "Scene", "Semantics",
    "basis_points", "bps_encode", "compute_sdf", "detect_floor_z", "load_scene", "preprocess_scene", "scene_digest",
]
