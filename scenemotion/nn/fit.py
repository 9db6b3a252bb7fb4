"""The minibatch Adam loop every network of scenemotion trains with (CPU, seeded, no global RNG)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

#: metrics are averaged over this many final steps
REPORT_LAST_STEPS = 50

BatchLoss = Callable[[torch.Tensor, torch.Generator], tuple[torch.Tensor, dict[str, float]]]
StepCallback = Callable[[int, dict[str, float]], None]


def adam_fit(model: torch.nn.Module, batch_loss: BatchLoss, n: int, steps: int, batch: int, lr: float,
             generator: torch.Generator, *, lr_factor: Callable[[int], float] | None = None,
             grad_clip: float | None = None, on_step: StepCallback | None = None) -> dict[str, float]:
    """Adam on `batch_loss(indices, generator)` over random minibatches of `batch` of `n` examples.

    `lr_factor(step)` scales the learning rate per step (warm-up, decay); `grad_clip` clips the gradient
    norm (recorded as the part "grad_norm"); `on_step(step, parts)` sees every step's loss parts (curves,
    logs). Leaves the model in eval mode; returns each loss part averaged over the last 50 steps.
    """
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor) if lr_factor is not None else None
    hist: list[dict[str, float]] = []
    for step in range(steps):
        idx = torch.randint(0, n, (min(batch, n),), generator=generator)
        loss, parts = batch_loss(idx, generator)
        opt.zero_grad()
        loss.backward()
        if grad_clip is not None:
            parts["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip))
        opt.step()
        if sched is not None:
            sched.step()
        if on_step is not None:
            on_step(step, parts)
        if step >= steps - REPORT_LAST_STEPS:
            hist.append(parts)
    model.eval()
    return {k: float(np.mean([h[k] for h in hist])) for k in hist[0]} if hist else {}
