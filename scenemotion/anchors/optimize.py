"""Anchor optimisation (supplement, "Optimization"; POSA's objective): L-BFGS over translation,
orientation and pose code of all anchors at once, with affordance (contact part on the scene),
penetration (TorchSDF), support (the parts that rest on something do: a lying body but its arms on the
bed, the soles of a sitting or standing body on the floor) and a regulariser to the initial anchor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from scenemotion.body.base import BodyModel
from scenemotion.config import AnchorConfig


@dataclass(frozen=True)
class OptimizeResult:
    pose: Tensor  #: (B, D)
    global_orient: Tensor  #: (B, 6)
    transl: Tensor  #: (B, 3)
    loss_before: float
    loss_after: float


def affordance_loss(sdf: Tensor, contact_mask: Tensor) -> Tensor:
    """(B,) mean |SDF| of each anchor's contact vertices. `sdf` (B, V), `contact_mask` (B, V) bool."""
    m = contact_mask.to(sdf.dtype)
    return (sdf.abs() * m).sum(1) / m.sum(1).clamp_min(1)


def penetration_loss(sdf: Tensor) -> Tensor:
    """(B,) mean penetration depth (metres) over all vertices."""
    return torch.relu(-sdf).mean(1)


def support_loss(sdf: Tensor, support_mask: Tensor, float_m: float) -> Tensor:
    """(B,) mean squared height (m²) above `float_m` of each anchor's resting vertices over the nearest
    surface. `sdf` (B, V), `support_mask` (B, V) bool."""
    m = support_mask.to(sdf.dtype)
    return (torch.relu(sdf - float_m).square() * m).sum(1) / m.sum(1).clamp_min(1)


def regulariser(pose: Tensor, pose0: Tensor, orient: Tensor, orient0: Tensor, transl: Tensor, transl0: Tensor,
                config: AnchorConfig) -> Tensor:
    """(B,) squared distance to the initial anchor, per group weighted."""
    return (config.w_opt_pose_reg * ((pose - pose0) ** 2).mean(1)
            + config.w_opt_orient_reg * ((orient - orient0) ** 2).mean(1)
            + config.w_opt_transl_reg * ((transl - transl0) ** 2).sum(1))


def anchor_loss(body: BodyModel, sdf_fn, pose: Tensor, orient: Tensor, transl: Tensor, contact_mask: Tensor,
                init: tuple[Tensor, Tensor, Tensor], config: AnchorConfig,
                support_mask: Tensor | None = None, arms: Tensor | None = None) -> Tensor:
    """(B,) total objective of each anchor."""
    out = body(pose, orient, transl)
    d = sdf_fn(out.vertices)
    loss = (config.w_opt_contact * affordance_loss(d, contact_mask)
            + config.w_opt_penetration * penetration_loss(d)
            + regulariser(pose, init[0], orient, init[1], transl, init[2], config))
    if support_mask is not None and config.w_opt_support > 0:
        loss = loss + config.w_opt_support * support_loss(resting_distance(out.vertices, d, arms), support_mask,
                                                          config.opt_support_m)
    return loss


def resting_distance(vertices: Tensor, sdf: Tensor, arms: Tensor | None) -> Tensor:
    """(B, V) how far each vertex is from something to rest on: the scene's SDF, and for the `arms` (vertex ids)
    also the rest of the body (an arm may lie on the chest; one raised in the air rests on nothing)."""
    if arms is None or not len(arms):
        return sdf
    rest = torch.ones(vertices.shape[1], dtype=torch.bool, device=vertices.device)
    rest[arms] = False
    arm, others = vertices[:, arms], vertices[:, rest]
    with torch.no_grad():  # the nearest body vertex of each arm vertex; the distance to it carries the gradient
        nearest = torch.cdist(arm, others).argmin(-1)
    on_body = (arm - torch.gather(others, 1, nearest[..., None].expand(-1, -1, 3))).norm(dim=-1)
    out = sdf.clone()
    out[:, arms] = torch.minimum(sdf[:, arms], on_body)
    return out


def optimize_anchors(body: BodyModel, sdf_fn, pose: Tensor, orient: Tensor, transl: Tensor, contact_mask: Tensor,
                     config: AnchorConfig, support_mask: Tensor | None = None,
                     arms: Tensor | None = None) -> OptimizeResult:
    """L-BFGS (strong-Wolfe line search) for `config.opt_iterations` iterations on the summed objective;
    `support_mask (B, V)`: the vertices of each anchor that rest on a surface (`support_loss`), `arms` the
    arm vertex ids, which may rest on the body too (`resting_distance`)."""
    init = (pose.detach().clone(), orient.detach().clone(), transl.detach().clone())
    p, o, t = (x.detach().clone().requires_grad_(True) for x in init)
    with torch.no_grad():
        before = float(anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config, support_mask, arms).mean())
    if config.opt_iterations > 0:
        opt = torch.optim.LBFGS([p, o, t], lr=config.opt_lr, max_iter=config.opt_iterations,
                                line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            opt.zero_grad()
            loss = anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config, support_mask, arms).sum()
            loss.backward()
            return loss

        opt.step(closure)
    with torch.no_grad():
        after = float(anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config, support_mask, arms).mean())
    return OptimizeResult(p.detach(), o.detach(), t.detach(), before, after)
