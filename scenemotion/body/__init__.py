"""Body models for every stage: the `BodyModel` interface, Anny by default, SMPL-X optionally, contact parts, pose code.

    from scenemotion.body import load_body
    body = load_body("anny", topology="lowres")          # 1229 vertices, pose_dim 222
    out = body(*body.rest_inputs(4))                      # BodyOutput(vertices (4, V, 3), joints (4, J, 3))
    body.parts["soles"]                                   # vertex indices
"""

from scenemotion.body.base import BodyModel, BodyOutput
from scenemotion.body.factory import KNOWN_BODIES, body_from_config, load_body
from scenemotion.body.parts import PART_NAMES, PartBones, contact_parts

__all__ = ["BodyModel", "BodyOutput", "KNOWN_BODIES", "load_body", "body_from_config", "PART_NAMES",
           "PartBones", "contact_parts"]
