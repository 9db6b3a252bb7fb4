"""Anchor optimisation (supplement, "Optimization"; POSA's objective): L-BFGS over translation,
orientation and pose code of all anchors at once, with affordance (contact part on the scene),
penetration (TorchSDF) and a regulariser to the initial anchor.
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


def regulariser(pose: Tensor, pose0: Tensor, orient: Tensor, orient0: Tensor, transl: Tensor, transl0: Tensor,
                config: AnchorConfig) -> Tensor:
    """(B,) squared distance to the initial anchor, per group weighted."""
    return (config.w_opt_pose_reg * ((pose - pose0) ** 2).mean(1)
            + config.w_opt_orient_reg * ((orient - orient0) ** 2).mean(1)
            + config.w_opt_transl_reg * ((transl - transl0) ** 2).sum(1))


def anchor_loss(body: BodyModel, sdf_fn, pose: Tensor, orient: Tensor, transl: Tensor, contact_mask: Tensor,
                init: tuple[Tensor, Tensor, Tensor], config: AnchorConfig) -> Tensor:
    """(B,) total objective of each anchor."""
    out = body(pose, orient, transl)
    d = sdf_fn(out.vertices)
    return (config.w_opt_contact * affordance_loss(d, contact_mask)
            + config.w_opt_penetration * penetration_loss(d)
            + regulariser(pose, init[0], orient, init[1], transl, init[2], config))


def optimize_anchors(body: BodyModel, sdf_fn, pose: Tensor, orient: Tensor, transl: Tensor, contact_mask: Tensor,
                     config: AnchorConfig) -> OptimizeResult:
    """L-BFGS (strong-Wolfe line search) for `config.opt_iterations` iterations on the summed objective."""
    init = (pose.detach().clone(), orient.detach().clone(), transl.detach().clone())
    p, o, t = (x.detach().clone().requires_grad_(True) for x in init)
    with torch.no_grad():
        before = float(anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config).mean())
    if config.opt_iterations > 0:
        opt = torch.optim.LBFGS([p, o, t], lr=config.opt_lr, max_iter=config.opt_iterations,
                                line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            opt.zero_grad()
            loss = anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config).sum()
            loss.backward()
            return loss

        opt.step(closure)
    with torch.no_grad():
        after = float(anchor_loss(body, sdf_fn, p, o, t, contact_mask, init, config).mean())
    return OptimizeResult(p.detach(), o.detach(), t.detach(), before, after)
