"""What every output file says about itself (issue 17): units, axes, rotation convention and skeleton.

One description, written into `motion.npz` (as `conventions`, a JSON string), the frame table's schema
metadata and the glTF `extras`, so that a file read without our README still says how to read it.
"""

from __future__ import annotations

import json
from typing import Any, Sequence

#: the format tag of the description; bump it when a field changes meaning
CONVENTIONS_FORMAT = "scenemotion.conventions/1"
#: the fixed part: world frame and rotation encoding of every output
WORLD = {
    "units": "metre",
    "up_axis": "+z",
    "front_axis": "-y",  # a body at yaw 0 faces -y; its left side is at +x
    "handedness": "right",
    "yaw": "radians about +z, counter-clockwise seen from above; yaw 0 faces -y",
    "rotation_6d": "first two columns of the rotation matrix, [R00, R10, R20, R01, R11, R21]; "
                   "decoded by Gram-Schmidt, third column = their cross product",
    "global_orient": "6D rotation of the root joint in the world",
    "pose": "6D rotation of each non-root joint relative to its parent, in the rest pose's world-aligned axes; "
            "joint k+1's block is pose[6k:6k+6]",
    "transl": "world position of joint 0 (the pelvis), metres",
}


def conventions(joint_names: Sequence[str], parents: Sequence[int], fps: float, body_model: str) -> dict[str, Any]:
    """The full description of one body's outputs: WORLD plus its skeleton, frame rate and body model.

    `parents[j]` is joint j's parent index (-1 for joint 0, the root, which is the pelvis)."""
    if len(joint_names) != len(parents):
        raise ValueError(f"{len(joint_names)} joint names but {len(parents)} parents")
    return {"format": CONVENTIONS_FORMAT, **WORLD, "fps": float(fps), "body_model": body_model,
            "joint_names": [str(n) for n in joint_names],
            "joint_parents": [-1, *(int(p) for p in list(parents)[1:])],
            "root_joint": f"{joint_names[0]} (the pelvis)"}


def conventions_json(joint_names: Sequence[str], parents: Sequence[int], fps: float, body_model: str) -> str:
    """`conventions(...)` as compact JSON with sorted keys (byte-stable for equal inputs)."""
    return json.dumps(conventions(joint_names, parents, fps, body_model), sort_keys=True, separators=(",", ":"))
