"""Is the body held up by something: floating frames, the largest vertex move, limb support at an anchor —
and the anchor optimisation's support term that brings a raised leg down onto the bed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scenemotion.anchors.optimize import optimize_anchors
from scenemotion.anchors.sample import body_arms
from scenemotion.body.base import carrier_mask
from scenemotion.body.pose_code import encode
from scenemotion.config import DEFAULT_ANCHORS
from scenemotion.metrics.support import (
    BELOW_PROBE_M,
    floating_frames,
    held_from_below,
    largest_vertex_move_m,
    limb_support,
    unsupported_frames,
)
from scenemotion.pipeline.quality import resting_ends

BED_Z = 0.5


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _lying(body, bones: dict[str, np.ndarray] | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A body on its back on a bed top at BED_Z (face up, head along +y), with local rotations `bones`."""
    local = np.tile(np.eye(3), (len(body.bone_names), 1, 1))
    for name, rot in (bones or {}).items():
        local[body.bone_names.index(name)] = rot
    pose = encode(torch.as_tensor(local[None], dtype=torch.float32))
    root = _rot_x(-90.0)  # the body's front (−y) turns up, its head (+z) along +y
    orient = torch.as_tensor(np.concatenate([root[:, 0], root[:, 1]])[None], dtype=torch.float32)
    transl = torch.zeros(1, 3)
    with torch.no_grad():
        v = body(pose, orient, transl).vertices[0].numpy()
    trunk = np.union1d(body.parts["back"].numpy(), body.parts["buttocks"].numpy())
    transl[0, 2] = float(BED_Z - v[trunk, 2].min() + 0.003)
    return pose, orient, transl


def _verts(body, pose, orient, transl) -> np.ndarray:
    with torch.no_grad():
        return body(pose, orient, transl).vertices[0].numpy()


def test_a_standing_body_rests_on_its_feet_and_a_hovering_one_does_not(body) -> None:
    rest = body(*body.rest_inputs(1)).vertices[0].detach().numpy()
    ends = resting_ends(body, "stand")
    on_floor = limb_support(rest, rest[:, 2], ends)  # the floor plane z = 0: SDF = height
    assert on_floor["lifted_m"] < 0.01 and on_floor["resting"] == 1.0
    up = rest + [0, 0, 0.2]
    hovering = limb_support(up, up[:, 2], ends)
    assert hovering["lifted_m"] == pytest.approx(0.2, abs=0.01) and hovering["resting"] == 0.0


def test_a_raised_arm_is_a_limb_resting_on_nothing_and_an_arm_on_the_body_is_not(body) -> None:
    ends = resting_ends(body, "lie")
    raised = _verts(body, *_lying(body, {"upperarm01.L": _rot_x(-90.0)}))  # the left arm points at the ceiling
    up = limb_support(raised, raised[:, 2] - BED_Z, ends)
    assert up["lifted_part"] == "left_hand" and up["lifted_m"] > 0.4 and up["resting"] < 1.0
    # the same hand laid on the chest: 50 cm above the bed, but resting on the body
    hand = ends["left_hand"][0]
    arms = body_arms(body).numpy()
    chest = np.setdiff1d(np.arange(body.num_vertices), np.concatenate([arms, ends["head"][0]]))
    top = chest[np.argmax(raised[chest, 2])]
    on_chest = raised.copy()
    on_chest[hand] += raised[top] - raised[hand][np.argmin(raised[hand, 2])] + [0.0, 0.0, 0.01]
    assert (on_chest[hand, 2] - BED_Z).min() > 0.15
    calm = limb_support(on_chest, on_chest[:, 2] - BED_Z, {"left_hand": ends["left_hand"]})
    assert calm["lifted_m"] < 0.03 and calm["resting"] == 1.0


def test_the_anchor_support_term_lowers_a_raised_leg_onto_the_bed(body) -> None:
    pose, orient, transl = _lying(body, {"upperleg01.L": _rot_x(-50.0)})  # the left leg 50° up off the bed
    ends = resting_ends(body, "lie")
    before = limb_support(_verts(body, pose, orient, transl), _verts(body, pose, orient, transl)[:, 2] - BED_Z, ends)
    assert before["lifted_part"] == "left_foot" and before["lifted_m"] > 0.3

    def bed(points: torch.Tensor) -> torch.Tensor:  # the bed top as a plane, the scene's SDF above it
        return points[..., 2] - BED_Z

    contact = torch.zeros(1, body.num_vertices, dtype=torch.bool)
    contact[0, body.parts["back"]] = True
    support = torch.ones(1, body.num_vertices, dtype=torch.bool)
    results = {}
    for w in (DEFAULT_ANCHORS.w_opt_support, 0.0):
        res = optimize_anchors(body, bed, pose, orient, transl, contact, DEFAULT_ANCHORS.replace(w_opt_support=w),
                               support, body_arms(body))
        v = _verts(body, res.pose, res.global_orient, res.transl)
        results[w] = limb_support(v, v[:, 2] - BED_Z, ends)["lifted_m"]
    assert results[DEFAULT_ANCHORS.w_opt_support] < 0.10  # the leg is down on the bed ...
    assert results[0.0] > 0.2  # ... which the other terms alone do not do


def test_floating_frames_and_the_largest_vertex_move() -> None:
    sdf = np.array([[0.01, 0.5], [0.2, 0.04], [-0.01, 0.3], [0.05, 0.06]])
    assert floating_frames(sdf) == pytest.approx(0.5)  # frames 1 and 3 touch nothing within 3 cm
    v = np.zeros((3, 2, 3))
    v[1, 1] = [0.0, 0.3, 0.0]
    v[2, 1] = [0.0, 0.35, 0.0]
    assert largest_vertex_move_m(v) == pytest.approx(0.3)
    assert largest_vertex_move_m(v[:1]) == 0.0


def _floor_and_bed(points: np.ndarray, bed_front_y: float) -> np.ndarray:
    """The SDF of a floor (z = 0) and a 0.5 m high bed reaching up to y = `bed_front_y` (points (..., 3))."""
    lo, hi = np.array([-1.0, bed_front_y - 2.0, 0.0]), np.array([1.0, bed_front_y, 0.5])
    q = np.maximum(lo - points, points - hi)
    box = np.where(q.max(-1) > 0, np.linalg.norm(np.maximum(q, 0), axis=-1), q.max(-1))
    return np.minimum(box, points[..., 2])


def test_a_body_with_its_toes_on_a_beds_side_is_unsupported_but_not_floating(body) -> None:
    """Squatting beside a bed with the feet 8 cm up and the toes pressed to the bed's side, a body touches the
    bed (not floating) but nothing under it holds it (unsupported); on the floor it is held."""
    rest = body(*body.rest_inputs(1)).vertices[0].detach().numpy()
    up = rest + [0.0, 0.0, 0.08]
    front = float(up[up[:, 2] < 0.23, 1].min())  # the rest body faces -y: the toes touch a bed in front of them
    frames = np.stack([rest, up])
    sdf = _floor_and_bed(frames, front)
    above = _floor_and_bed(frames + [0.0, 0.0, BELOW_PROBE_M], front)
    assert floating_frames(sdf) == 0.0  # the toes touch the bed in both frames
    held = held_from_below(sdf, above)
    carriers = carrier_mask(body).numpy()
    assert 0 < (~carriers).sum() == len(body.parts["hands"])  # the hands, and only they, carry nothing
    assert held[0, carriers].any() and not held[1, carriers].any()
    assert unsupported_frames(held, carriers) == pytest.approx(0.5)
    hands_only = np.zeros_like(held)  # only the hands held (a hand on a bed's top): nothing carries the body
    hands_only[:, body.parts["hands"].numpy()] = True
    assert unsupported_frames(hands_only, carriers) == 1.0


def test_held_vertices_read_the_sdf_over_the_near_vertices_as_over_all_of_them(body) -> None:
    """`pipeline.quality.held_vertices` reads the SDF over a vertex only where it is near a surface; the result
    equals `held_from_below` on every vertex."""
    from types import SimpleNamespace

    from scenemotion.pipeline.quality import held_vertices

    rest = body(*body.rest_inputs(1)).vertices[0].detach().numpy()
    frames = np.stack([rest, rest + [0.0, 0.0, 0.08], rest + [0.0, 0.0, 0.02]])
    front = float(frames[1][frames[1][:, 2] < 0.23, 1].min())
    scene = SimpleNamespace(sdf=SimpleNamespace(query=lambda p: _floor_and_bed(np.asarray(p), front)))
    sdf = _floor_and_bed(frames, front)
    everywhere = held_from_below(sdf, _floor_and_bed(frames + [0.0, 0.0, BELOW_PROBE_M], front))
    held = held_vertices(scene, frames, sdf)
    np.testing.assert_array_equal(held, everywhere)
    assert held[0].any() and not held[1].any() and held[2].any()  # on the floor, 8 cm up, 2 cm up
