"""Which frames of a motion the optimisation's Adam steps work on: those that need it, with a margin.

A frame whose body is clear of the scene, held by a surface and whose stance feet are on the floor and still gives
every scene term nothing to do; at the start of the optimisation its residual's gradient comes only from its
neighbours. On the walks of a completed motion that is most frames (docs/performance.md, "Calm frames"), so the
steps pose only the stretches around the frames that need work (`FrameWindows`), cut out and laid end to end; the
frames between keep the input exactly, as anchors do, and the residual rises from them over the anchor taper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor


@dataclass(frozen=True)
class FrameWindows:
    """Stretches of a `n_frames` motion, laid end to end: `index (T',)` the frames they hold, in order;
    `segments` their `(start, end)` within those T' frames; `contiguous (T' - 1,)` bool whether kept frames `i`
    and `i + 1` follow each other in the motion; `pins (T',)` bool the kept frames next to a left-out one (they keep
    the input, so that each stretch joins the untouched frames beside it)."""

    n_frames: int
    index: Tensor
    segments: tuple[tuple[int, int], ...]
    contiguous: Tensor
    pins: Tensor

    @classmethod
    def around(cls, needs_work: np.ndarray, margin: int, min_gap: int = 0) -> "FrameWindows":
        """The frames within `margin` of one that `needs_work (T,)` bool, gaps of left-out frames shorter than
        `min_gap` filled (a short gap saves little and costs two pinned joins)."""
        need = np.asarray(needs_work, dtype=bool).reshape(-1)
        n = len(need)
        keep = ndimage.binary_dilation(need, iterations=margin) if margin > 0 and need.any() else need.copy()
        starts, ends = _runs(keep)
        for left_end, right_start in zip(ends[:-1], starts[1:]):  # fill short gaps between kept runs
            if right_start - left_end < min_gap:
                keep[left_end:right_start] = True
        starts, ends = _runs(keep)
        index = np.flatnonzero(keep)
        segments, pins, at = [], np.zeros(len(index), bool), 0
        for s, e in zip(starts, ends):
            segments.append((at, at + int(e - s)))
            if s > 0:
                pins[at] = True
            if e < n:
                pins[at + int(e - s) - 1] = True
            at += int(e - s)
        return cls(n, torch.as_tensor(index, dtype=torch.long), tuple(segments),
                   torch.as_tensor(np.diff(index) == 1, dtype=torch.bool), torch.as_tensor(pins))

    @property
    def complete(self) -> bool:
        """Whether every frame of the motion is kept (then there is nothing to cut)."""
        return len(self.index) == self.n_frames


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends (exclusive) of the runs of True in `mask (T,)`."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
