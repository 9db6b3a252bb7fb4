"""Torch thread settings for the small, latency-bound tensor work of inference.

The per-sample work of `populate` (a few hundred frames, ~300 body vertices) gains nothing from
intra-op threads, and on shared, busy cores two spinning threads ran the motion optimisation 50×
slower than one (265 s vs 5 s). Parallelism comes from running rooms side by side instead.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block, restoring the previous setting after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
