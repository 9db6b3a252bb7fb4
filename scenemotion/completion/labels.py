"""Per-frame action labels of a completed motion (stage 3), in the corpus' label set (issue 17).

`complete_sequence` builds a motion from three kinds of segments, and labels each by what it is:

- the `hold_frames` rest at an interaction anchor: that anchor's action (`sit`, `lie`, `stand`, …);
- the completed piece that leaves an anchor where the body is not upright (sit, lie, squat): the
  corpus' getting-up transition, `sit_to_stand`, `squat_to_stand`; getting up from lying is
  `lie_to_sit` over its first half and `sit_to_stand` over its second, the route the corpus takes
  (`datasets/corpus/bedside.py`: lie → lie_to_sit → sit → sit_to_stand);
- the completed piece that reaches such an anchor: the getting-down transition, `stand_to_sit`,
  `stand_to_squat`; lying down is `stand_to_sit` over its first half and `sit_to_lie` over its second,
  as the corpus lies down (`stand_to_lie` stays in the label set for other data, never used here);
- every other piece (the walk along the planned path, between intermediate walk anchors): the
  intermediate action, `walk`.

A path short enough to be one piece between two non-upright anchors gets both: its first half the
getting-up label, its second half the getting-down one. Those pieces are the ones `split_points`
cuts to the anchor's connector (at least `transition_piece_m`), the part of the path over which the network gets the body up or
down; the label says which piece synthesised the transition, not the frame where the pelvis crosses
a height. The frame at which an anchor is reached keeps the anchor's own action.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: actions at which the body stands or walks: no transition next to them
UPRIGHT_ACTIONS = ("stand", "walk")
#: labels of the piece that leaves a non-upright anchor, spread evenly over its frames
GET_UP = {"sit": ("sit_to_stand",), "squat": ("squat_to_stand",), "lie": ("lie_to_sit", "sit_to_stand")}
#: labels of the piece that reaches a non-upright anchor
GET_DOWN = {"sit": ("stand_to_sit",), "squat": ("stand_to_squat",), "lie": ("stand_to_sit", "sit_to_lie")}


def _spread(labels: Sequence[str], n: int) -> np.ndarray:
    """`n` frames labelled by `labels` in order, each over an equal share (earlier ones get the extra frame)."""
    parts = np.array_split(np.arange(n), len(labels))
    return np.concatenate([np.full(len(p), lab, dtype=object) for p, lab in zip(parts, labels)])


def getting_up(action: str) -> tuple[str, ...]:
    """Labels of the piece leaving an anchor of `action`; () when the body is upright there."""
    return () if action in UPRIGHT_ACTIONS else GET_UP.get(action, (f"{action}_to_stand",))


def getting_down(action: str) -> tuple[str, ...]:
    """Labels of the piece reaching an anchor of `action`; () when the body is upright there."""
    return () if action in UPRIGHT_ACTIONS else GET_DOWN.get(action, (f"stand_to_{action}",))


def path_labels(start_action: str, end_action: str, pieces: int, frames_per_piece: int,
                moving: str = "walk") -> list[np.ndarray]:
    """Labels `(frames_per_piece,)` of each of the `pieces` completed pieces of one path from an anchor of
    `start_action` to one of `end_action` (see the module docstring for the rule)."""
    out = [np.full(frames_per_piece, moving, dtype=object) for _ in range(pieces)]
    up, down = getting_up(start_action), getting_down(end_action)
    if pieces == 1 and up and down:
        half = (frames_per_piece + 1) // 2
        out[0] = np.concatenate([_spread(up, half), _spread(down, frames_per_piece - half)])
        return out
    if up:
        out[0] = _spread(up, frames_per_piece)
    if down:
        out[-1] = _spread(down, frames_per_piece)
    return out


__all__ = ["UPRIGHT_ACTIONS", "GET_UP", "GET_DOWN", "getting_up", "getting_down", "path_labels"]
