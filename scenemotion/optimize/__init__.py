"""Motion optimisation after completion (supplement "Optimization"): Adam on foot contact, scene penetration,
smoothness and fidelity terms (`losses`), run over whole sequences by `optimize_motion` (`motion`)."""

from scenemotion.optimize.losses import GridSampleSDF, GroundHeight, as_ground
from scenemotion.optimize.motion import (
    TERMS,
    FinalMotion,
    MotionObjective,
    MotionOptimResult,
    PenetrationStats,
    detect_stance,
    foot_skate_m,
    optimization_vertex_ids,
    optimize_motion,
    optimize_sequence,
    penetration_stats,
)

__all__ = ["FinalMotion", "GridSampleSDF", "GroundHeight", "MotionObjective", "MotionOptimResult", "PenetrationStats",
           "TERMS", "as_ground", "detect_stance", "foot_skate_m", "optimization_vertex_ids", "optimize_motion",
           "optimize_sequence", "penetration_stats"]
