"""The paper's evaluation metrics (§4 and supplement): anchor diversity (K-means entropy and cluster distance),
path diversity and a naturalness proxy, APD / FD / foot skating for motions, non-collision and contact.

numpy arrays in, floats or arrays out; only `physical.body_sdf_values` poses a body (torch).
"""

from scenemotion.metrics.diversity import (
    MetricInputError,
    anchor_diversity,
    anchor_features,
    cluster_entropy,
    features_from_anchors,
    kmeans,
    mean_distance_to_centre,
    placement_features,
)
from scenemotion.metrics.motion import (
    apd,
    fd,
    feet_from_vertices,
    foot_skating,
    frechet_distance,
    gaussian_fit,
    max_frame_jump_m,
    motion_features,
)
from scenemotion.metrics.paths import (
    FRACTIONS,
    distances_at_fractions,
    floor_clearance,
    length_ratio,
    mean_clearance,
    mean_distance_to_path,
    naturalness,
    path_diversity,
    path_length_m,
    points_at_fractions,
    resample_by_arclength,
    sdf_clearance,
    turning_deg_per_m,
)
from scenemotion.metrics.physical import (
    CONTACT_THRESHOLD_M,
    DEEP_PENETRATION_M,
    body_scene_scores,
    body_sdf_values,
    contact,
    contact_per_frame,
    deep_penetration,
    non_collision,
    non_collision_per_frame,
    outside_room,
    outside_room_per_frame,
)

__all__ = [
    "CONTACT_THRESHOLD_M", "DEEP_PENETRATION_M", "FRACTIONS", "anchor_diversity", "anchor_features", "apd",
    "body_scene_scores", "body_sdf_values", "cluster_entropy", "contact", "contact_per_frame", "deep_penetration",
    "distances_at_fractions", "fd", "features_from_anchors", "feet_from_vertices", "floor_clearance",
    "foot_skating", "frechet_distance", "gaussian_fit", "kmeans", "length_ratio", "max_frame_jump_m",
    "mean_clearance", "mean_distance_to_centre", "mean_distance_to_path", "MetricInputError", "motion_features",
    "naturalness", "non_collision", "non_collision_per_frame", "outside_room", "outside_room_per_frame",
    "path_diversity", "path_length_m", "placement_features", "points_at_fractions", "resample_by_arclength",
    "sdf_clearance", "turning_deg_per_m",
]
