"""Anchor actions: which actions stage 1 places, their one-hot code and the body part each one touches with."""

from __future__ import annotations

from typing import Iterable, Sequence

import torch

from scenemotion.errors import UnknownActionError

#: actions an anchor can have (the corpus's steady actions; transitions are never anchors)
ANCHOR_ACTIONS: tuple[str, ...] = ("stand", "sit", "lie", "squat", "walk")
#: the body part (BodyModel.parts key) that must touch the scene for each action
CONTACT_PART = {"stand": "soles", "walk": "soles", "squat": "soles", "sit": "buttocks", "lie": "back"}
#: where the contact part rests: "floor", "seat" (seat_band_m) or "bed" (lie_band_m)
SUPPORT = {"stand": "floor", "walk": "floor", "squat": "floor", "sit": "seat", "lie": "bed"}
#: scene labels the contact part may touch (semantic term of the score)
ALLOWED_LABELS = {"stand": ("floor",), "walk": ("floor",), "squat": ("floor",),
                  "sit": ("chair", "sofa", "bed"), "lie": ("bed", "sofa")}


def check_actions(actions: Iterable[str], known: Sequence[str] = ANCHOR_ACTIONS) -> tuple[str, ...]:
    """The actions as a tuple; raises UnknownActionError (listing the known ones) on the first unknown one.
    An action may name its target furniture, `sit@armchair` (`anchors.targets`): the action is checked."""
    out = tuple(str(a).strip() for a in actions)
    for a in out:
        if a.partition("@")[0].strip() not in known:
            raise UnknownActionError(a.partition("@")[0].strip(), known)
    return out


def one_hot(actions: Sequence[str], known: Sequence[str] = ANCHOR_ACTIONS) -> torch.Tensor:
    """`(N, len(known))` float one-hot of `actions`."""
    check_actions(actions, known)
    idx = torch.tensor([list(known).index(a) for a in actions], dtype=torch.long)
    return torch.nn.functional.one_hot(idx, len(known)).to(torch.float32)
