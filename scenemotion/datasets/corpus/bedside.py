"""Getting onto and off a bed or sofa for the corpus: sitting on its edge with the feet on the floor, swinging the
legs up onto it and lying back (and the reverse), with the body resting on the mattress in every frame.

`RoomEpisodes.activity("lie")` (episodes.py) strings these together: stand_to_sit onto the edge, a short sit,
sit_to_lie, lie, lie_to_sit back onto the edge, sit, sit_to_stand. A single slerp from standing (or sitting on
the edge) into the lying placement, as the corpus had before, swings the rigid body about the pelvis through the
mattress; here the way down goes through two keyframes:

    edge       sitting on the edge, facing out of it, feet on the floor (`feet_on_floor`)
    lifted     legs lifted straight out over the floor, trunk leaning back a little, barely turned
    long-sit   turned to sit along the bed, trunk upright, legs already where they lie in the lying pose
    lying      the lying placement

and from long-sit to lying the legs keep their place in the world while the trunk lies back (each frame's hip
rotation is solved for it). Every frame's height is then settled onto the support under it (`settle`): the
lowest the body can be without going into the scene, blended so that the end frames are the placements' own.
"""

from __future__ import annotations

import numpy as np

from scenemotion.datasets.corpus.gait import TOE_M, RigGeometry
from scenemotion.datasets.corpus.kinematics import heading_yaw, slerp_rotations, smoothstep, two_bone_ik, yaw_matrix
from scenemotion.datasets.corpus.placement import Poser
from scenemotion.datasets.corpus.poses import axis_rotation, euler_xyz
from scenemotion.geometry.sdf import SDFGrid

#: local (T, N, 3, 3), root (T, 3, 3), transl (T, 3)
Frames = tuple[np.ndarray, np.ndarray, np.ndarray]

#: outward slides of the pelvis towards the edge (m) and heights of the ankles above a flat foot on the floor (m)
#: tried, in that order of preference (lowest feet first), for sitting on an edge with the feet down
EDGE_SLIDES_M = np.arange(0.0, 0.161, 0.02)
FOOT_LIFTS_M = np.arange(0.0, 0.121, 0.02)
#: the toes point down by at most this much to reach the floor from a high seat
MAX_TOE_DOWN_DEG = 45.0
#: settle searches this far up and down (m), in steps of SETTLE_STEP_M, refined linearly between steps
SETTLE_RANGE_M = 0.25
SETTLE_STEP_M = 0.01
#: settled frames go no deeper into the scene than this (the corpus placements allow 2 cm), nor than the end frames
SETTLE_DEPTH_M = 0.015
#: frames over which the settling fades out towards the (unchanged) first and last frame
SETTLE_FADE = 6


def lying_yaw(root: np.ndarray) -> float:
    """Yaw (radians) of a lying root rotation (3, 3): that of an upright body facing its feet, i.e. its head
    (the rest body's +z) points along yaw_matrix(yaw) @ +Y."""
    head = root[:, 2]
    return float(np.arctan2(-head[0], head[1]))


def _legs(bone_names: tuple[str, ...]) -> dict[str, dict[str, int]]:
    return {s: {b: bone_names.index(f"{b}.{s}") for b in ("upperleg01", "upperleg02", "lowerleg01", "lowerleg02",
                                                         "foot")} for s in "LR"}


def feet_on_floor(poser: Poser, sdf: SDFGrid, rig: RigGeometry, local: np.ndarray, root: np.ndarray,
                  transl: np.ndarray, facing: np.ndarray, floor_z: float, max_penetration_m: float = 0.02,
                  contact_m: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """A seated pose (local (N, 3, 3), root, pelvis transl) with its feet put on the floor: (local, transl).

    Each leg reaches by two-bone IK for an ankle over the sit pose's own ankle (x, y), a flat foot's height
    above the floor; on a seat too high for that the pelvis slides towards the edge (so the thighs can slope
    down past it) and, failing that, the ankle stays higher with the toes pointed down to the floor. The
    first candidate (lowest feet, then least slide) whose vertices stay within `max_penetration_m` of the
    scene and whose buttocks stay within `contact_m` of the seat wins; the pose is returned unchanged when
    none does. Deterministic: no random draws.
    """
    legs = _legs(poser.bone_names)
    _, joints0 = poser.fk(local[None], root[None], transl[None])
    names = poser.joint_names
    yaw = float(heading_yaw(facing))
    candidates = [(s, h) for h in FOOT_LIFTS_M for s in EDGE_SLIDES_M]
    locals_, transls = [], []
    for slide, lift in candidates:
        t = transl.copy()
        t[:2] += slide * np.asarray(facing, dtype=np.float64)
        pose = local.copy()
        for side, idx in legs.items():
            ankle_h = float(rig.ankle[side][2])
            hip = t + root @ (rig.hip[side] - rig.root)
            target = joints0[0, names.index(f"foot.{side}")].astype(np.float64)
            target[:2] += slide * np.asarray(facing, dtype=np.float64)
            target[2] = floor_z + ankle_h + 0.005 + lift
            h, k, _ = two_bone_ik(rig.knee[side] - rig.hip[side], rig.ankle[side] - rig.knee[side],
                                  (root.T @ (target - hip))[None])
            # toes down just enough for the toe tip to reach the floor (sole length TOE_M ahead of the ankle)
            radius, phase = np.hypot(ankle_h, TOE_M), np.arctan2(TOE_M, ankle_h)
            pitch = phase - np.arccos(np.clip((ankle_h + lift) / radius, -1.0, 1.0)) if lift > 0 else 0.0
            world_foot = yaw_matrix(yaw) @ axis_rotation("x", min(np.degrees(pitch), MAX_TOE_DOWN_DEG))
            pose[idx["upperleg01"]], pose[idx["lowerleg01"]] = h[0], k[0]
            pose[idx["upperleg02"]] = pose[idx["lowerleg02"]] = np.eye(3)
            pose[idx["foot"]] = (h[0] @ k[0]).T @ root.T @ world_foot
        locals_.append(pose)
        transls.append(t)
    locals_, transls = np.stack(locals_), np.stack(transls)
    verts, _ = poser.fk(locals_, np.repeat(root[None], len(candidates), axis=0), transls)
    values = sdf.query(verts)
    penetration = np.maximum(-values.min(axis=1), 0.0)
    contact = np.abs(values[:, poser.parts["buttocks"]]).min(axis=1)
    ok = np.flatnonzero((penetration <= max_penetration_m) & (contact <= contact_m))
    if len(ok) == 0:
        return local, transl
    return locals_[ok[0]], transls[ok[0]]


def settle(poser: Poser, sdf: SDFGrid, local: np.ndarray, root: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """Pelvis positions (T, 3) of frames (T, ...) lowered or raised onto the support under the body.

    Per frame, the lowest height (within ±SETTLE_RANGE_M of `transl`) at which the body goes no deeper
    into the scene (smallest SDF over its vertices) than the end frames do, at most SETTLE_DEPTH_M and at
    least 0: so it neither floats nor sinks in. The first and last frames are keyframes placed by `place`
    (a few millimetres off or into the surface, 2 cm at most); they stay exactly as given, the correction
    fading in over SETTLE_FADE frames from either end.
    """
    verts, _ = poser.fk(local, root, transl)
    offsets = np.arange(-SETTLE_RANGE_M, SETTLE_RANGE_M + 1e-9, SETTLE_STEP_M)
    lowest = np.empty((len(verts), len(offsets)))
    for k, dz in enumerate(offsets):
        lowest[:, k] = sdf.query(verts + np.array([0.0, 0.0, dz], dtype=verts.dtype)).min(axis=1)
    ends = sdf.query(verts[[0, -1]]).min(axis=1)
    ramp = np.linspace(0.0, 1.0, len(verts))
    target = np.clip((1 - ramp) * ends[0] + ramp * ends[1], -SETTLE_DEPTH_M, 0.0)
    free = lowest >= target[:, None]
    dz = np.empty(len(verts))
    for t in range(len(verts)):
        k = int(np.argmax(free[t])) if free[t].any() else int(np.argmax(lowest[t]))
        if k > 0 and free[t, k]:  # the crossing between offsets k - 1 (too deep) and k
            a, b = lowest[t, k - 1], lowest[t, k]
            dz[t] = offsets[k - 1] + SETTLE_STEP_M * (target[t] - a) / max(b - a, 1e-9)
        else:
            dz[t] = offsets[k]
    t = np.arange(len(verts))
    fade = max(1, min(SETTLE_FADE, (len(verts) - 1) // 2))
    dz -= (1 - smoothstep(t / fade)) * dz[0] + (1 - smoothstep((len(verts) - 1 - t) / fade)) * dz[-1]
    out = transl.copy()
    out[:, 2] += dz
    return out


def _keyed(keys: list[tuple[np.ndarray, np.ndarray, np.ndarray]], at: list[float], u: np.ndarray) -> Frames:
    """Frames at `u` (T,) in [0, 1] through keyframes (local, root, transl) at parameters `at` (0 ... 1):
    per-bone and root slerp, linear pelvis, between consecutive keys."""
    local = np.empty((len(u),) + keys[0][0].shape)
    root = np.empty((len(u), 3, 3))
    transl = np.empty((len(u), 3))
    seg = np.clip(np.searchsorted(at, u, side="right") - 1, 0, len(keys) - 2)
    for s in range(len(keys) - 1):
        m = seg == s
        if not m.any():
            continue
        w = (u[m] - at[s]) / (at[s + 1] - at[s])
        (la, ra, ta), (lb, rb, tb) = keys[s], keys[s + 1]
        local[m] = slerp_rotations(la, lb, w)
        root[m] = slerp_rotations(ra[None], rb[None], w)[:, 0]
        transl[m] = ta[None] + w[:, None] * (tb - ta)[None]
    return local, root, transl


def lie_down(poser: Poser, sdf: SDFGrid, edge: Frames, lying: Frames, rng: np.random.Generator,
             fps: float = 30.0) -> Frames:
    """Frames from sitting on the edge (`edge`: local (N, 3, 3), root, transl; included as frame 0) to the lying
    placement (`lying`, the last frame): legs up and round onto the bed, then lying back. Played backwards it
    is getting up to the edge. Random draws (timing, leg lift, lean) all come from `rng`."""
    bones = poser.bone_names
    legs = _legs(bones)
    (el, er, et), (ll, lr, lt) = edge, lying
    swing_s, back_s = rng.uniform(1.2, 1.8), rng.uniform(1.0, 1.6)
    thigh_up, knee, lean_lift, lean_sit = rng.uniform(15, 25), rng.uniform(15, 30), rng.uniform(8, 15), rng.uniform(5, 20)
    turned, lift_at = rng.uniform(0.1, 0.25), rng.uniform(0.3, 0.4)
    yaw_edge = float(np.arctan2(er[1, 0], er[0, 0]))
    yaw_lie = lying_yaw(lr)
    turn = (yaw_lie - yaw_edge + np.pi) % (2 * np.pi) - np.pi

    # lifted: legs out straight over the floor in front of the edge, the trunk leaning back to balance them
    lifted_root = yaw_matrix(yaw_edge + turned * turn) @ axis_rotation("x", -lean_lift)
    lifted = el.copy()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        lifted[legs[side]["upperleg01"]] = euler_xyz(x=-(90 + thigh_up - lean_lift), y=-sign * 5.0)
        lifted[legs[side]["upperleg02"]] = lifted[legs[side]["lowerleg02"]] = np.eye(3)
        lifted[legs[side]["lowerleg01"]] = euler_xyz(x=knee)
        lifted[legs[side]["foot"]] = euler_xyz(x=15.0)
    lifted_t = et + 0.1 * (lt - et)
    lifted_t[2] = et[2]

    # long-sit: sitting along the bed where the pelvis will lie, the legs where they lie in the lying pose
    sit_root = yaw_matrix(yaw_lie) @ axis_rotation("x", -lean_sit)

    def legs_lying(root: np.ndarray) -> np.ndarray:
        """Hip rotations (T, 2, 3, 3) under root rotations (T, 3, 3) that keep the thighs where they lie."""
        return np.stack([np.einsum("tji,jk->tik", root, lr @ ll[legs[s]["upperleg01"]]) for s in "LR"], axis=1)

    sit = el.copy()
    for s in "LR":
        for b in ("upperleg02", "lowerleg01", "lowerleg02", "foot"):
            sit[legs[s][b]] = ll[legs[s][b]]
    sit[[legs["L"]["upperleg01"], legs["R"]["upperleg01"]]] = legs_lying(sit_root[None])[0]
    sit_t = np.array([lt[0], lt[1], et[2]])

    n_swing, n_back = max(3, int(round(swing_s * fps))), max(3, int(round(back_s * fps)))
    u = smoothstep(np.arange(n_swing + 1) / n_swing)
    swing = _keyed([(el, er, et), (lifted, lifted_root, lifted_t), (sit, sit_root, sit_t)], [0.0, lift_at, 1.0], u)
    w = smoothstep(np.arange(1, n_back + 1) / n_back)
    back_root = slerp_rotations(sit_root[None], lr[None], w)[:, 0]
    back_local = slerp_rotations(sit, ll, w)
    back_local[:, [legs["L"]["upperleg01"], legs["R"]["upperleg01"]]] = legs_lying(back_root)
    back_local[-1], back_root[-1] = ll, lr
    back_t = sit_t[None] + w[:, None] * (lt - sit_t)[None]
    local, root, transl = (np.concatenate([a, b]) for a, b in zip(swing, (back_local, back_root, back_t)))
    return local, root, settle(poser, sdf, local, root, transl)


def settled_blend(poser: Poser, sdf: SDFGrid, a: Frames, b: Frames, n: int) -> Frames:
    """`n` frames easing from a to b (a excluded, b included) as `episodes.blend` does, each settled onto
    the support under it (stand_to_sit onto an edge, sit_to_stand off it: no floating, no sinking in)."""
    t = smoothstep(np.arange(0, n + 1) / n)
    local = slerp_rotations(a[0], b[0], t)
    root = slerp_rotations(a[1][None], b[1][None], t)[:, 0]
    transl = a[2][None] + t[:, None] * (b[2] - a[2])[None]
    transl = settle(poser, sdf, local, root, transl)
    return local[1:], root[1:], transl[1:]
