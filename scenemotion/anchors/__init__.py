"""Stage 1: diverse human-scene interaction anchors (paper §3.2) — pose CVAE, POSA-like placement with
the same-action penalty S, Place Refiner R and L-BFGS optimisation. Entry point: `sample_anchors`.
"""

from scenemotion.anchors.actions import ANCHOR_ACTIONS, CONTACT_PART, check_actions
from scenemotion.anchors.checkpoints import AnchorModels, load_models
from scenemotion.anchors.cvae import PlaceRefiner, PoseCVAE
from scenemotion.anchors.sample import Anchors, sample_anchors

__all__ = ["ANCHOR_ACTIONS", "CONTACT_PART", "AnchorModels", "Anchors", "PlaceRefiner", "PoseCVAE", "check_actions",
           "load_models", "sample_anchors"]
