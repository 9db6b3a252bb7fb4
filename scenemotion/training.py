"""The minibatch Adam loop every network of scenemotion trains with (CPU, seeded, no global RNG)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

#: metrics are averaged over this many final steps
REPORT_LAST_STEPS = 50

BatchLoss = Callable[[torch.Tensor, torch.Generator], tuple[torch.Tensor, dict[str, float]]]


def adam_fit(model: torch.nn.Module, batch_loss: BatchLoss, n: int, steps: int, batch: int, lr: float,
             generator: torch.Generator) -> dict[str, float]:
    """Adam on `batch_loss(indices, generator)` over random minibatches of `batch` of `n` examples.

    Leaves the model in eval mode; returns each loss part averaged over the last 50 steps.
    """
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    hist: list[dict[str, float]] = []
    for step in range(steps):
        idx = torch.randint(0, n, (min(batch, n),), generator=generator)
        loss, parts = batch_loss(idx, generator)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step >= steps - REPORT_LAST_STEPS:
            hist.append(parts)
    model.eval()
    return {k: float(np.mean([h[k] for h in hist])) for k in hist[0]} if hist else {}
