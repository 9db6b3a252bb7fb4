"""BVH motion files: a general parser, forward kinematics and resampling to the corpus frame rate.

Feeds the mocap part of the motion corpus (`scenemotion.datasets.mocap`): a BVH file is read into a
`BVHClip` in the file's own axes and units; `scenemotion.datasets.retarget` maps it onto our body.

Conventions (those of the BVH format as Biovision, MotionBuilder and Blender read it):
- A joint's rotation channels, in the order listed, compose as intrinsic rotations: for
  `Zrotation Yrotation Xrotation` the local rotation is `Rz @ Ry @ Rx` (degrees in the file).
- A child's position is `parent_position + parent_world_rotation @ child_offset`; a joint with
  position channels uses their values in place of its OFFSET (for the root: its position in the file's
  world frame).
- `End Site` blocks become joints named `<parent>_end` with no channels, so FK also gives the tips
  (toes, head top, fingers).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from scenemotion.errors import MotionFileError

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
CORPUS_FPS = 30.0  #: frame rate of every corpus motion

_SNAP = 1e-4  #: resampling: an output time this close (in frames) to a source frame takes that frame
_FIX = "check that it is a complete BVH file (HIERARCHY, then MOTION with Frames and Frame Time)"


@dataclass(frozen=True)
class BVHClip:
    """A parsed BVH motion in the file's axes and units.

    `joint_names (J,)`, `parents (J,)` (−1 for the root), `offsets (J, 3)`, `channels` (per joint, a
    tuple of channel names; empty for end sites), `frame_time` (seconds), `root_positions (T, 3)`,
    `local_rotations (T, J, 3, 3)` (identity for end sites), and `translations (T, J, 3)`: each joint's
    local translation per frame (its OFFSET, or its position channels where it has them).
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    root_positions: np.ndarray
    local_rotations: np.ndarray
    translations: np.ndarray
    source: str = "<string>"

    @property
    def n_frames(self) -> int:
        return int(self.local_rotations.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return (self.n_frames - 1) * self.frame_time

    def index(self, name: str) -> int:
        """Position of joint `name` in `joint_names`."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise MotionFileError(self.source, f"has no joint {name!r}",
                                  f"use one of: {', '.join(self.joint_names)}") from None

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions `(T, J, 3)` and world rotations `(T, J, 3, 3)` of every joint, in file units."""
        n_frames, n_joints = self.local_rotations.shape[:2]
        pos = np.zeros((n_frames, n_joints, 3))
        rot = np.zeros((n_frames, n_joints, 3, 3))
        for j, p in enumerate(self.parents):  # parents come before children (file order)
            if p < 0:
                pos[:, j] = self.translations[:, j]
                rot[:, j] = self.local_rotations[:, j]
            else:
                pos[:, j] = pos[:, p] + np.einsum("tik,tk->ti", rot[:, p], self.translations[:, j])
                rot[:, j] = rot[:, p] @ self.local_rotations[:, j]
        return pos, rot

    def rest_positions(self) -> np.ndarray:
        """`(J, 3)` joint positions of the skeleton with every rotation zero (root at the origin)."""
        pos = np.zeros((len(self.parents), 3))
        for j, p in enumerate(self.parents):
            pos[j] = 0.0 if p < 0 else pos[p] + self.offsets[j]
        return pos


# ---- parsing ---------------------------------------------------------------------------------

class _Tokens:
    """Whitespace-separated tokens of the HIERARCHY section, with line numbers for error messages."""

    def __init__(self, text: str, source: str) -> None:
        self.items: list[tuple[str, int]] = []
        for number, line in enumerate(text.splitlines(), start=1):
            self.items.extend((tok, number) for tok in line.split())
        self.pos = 0
        self.source = source

    def error(self, problem: str, fix: str = _FIX) -> MotionFileError:
        line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return MotionFileError(self.source, f"line {line}: {problem}", fix)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        tok = self.next(repr(word))
        if tok != word:
            self.pos -= 1
            raise self.error(f"expected {word!r}, found {tok!r}")

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.pos -= 1
            raise self.error(f"expected a number for {what}, found {tok!r}") from None
        if not np.isfinite(value):
            self.pos -= 1
            raise self.error(f"{what} is {tok}")
        return value


def _parse_joint(tokens: _Tokens, name: str, parent: int, names: list[str], parents: list[int],
                 offsets: list[np.ndarray], channels: list[tuple[str, ...]]) -> None:
    """One `{ OFFSET ... CHANNELS ... (JOINT | End Site)* }` block, appended depth-first."""
    index = len(names)
    if name in names:
        raise tokens.error(f"joint name {name!r} appears twice", "give every joint a unique name")
    names.append(name)
    parents.append(parent)
    tokens.expect("{")
    tokens.expect("OFFSET")
    offsets.append(np.array([tokens.number(f"the OFFSET of {name}") for _ in range(3)]))
    chans: tuple[str, ...] = ()
    if tokens.peek() == "CHANNELS":
        tokens.next("CHANNELS")
        count = tokens.number(f"the channel count of {name}")
        if count != int(count) or not 0 <= count <= 6:
            raise tokens.error(f"joint {name!r} declares {count:g} channels; a joint has 0 to 6")
        chans = tuple(tokens.next(f"a channel name of {name}") for _ in range(int(count)))
        known = ROTATION_CHANNELS + POSITION_CHANNELS
        bad = [c for c in chans if c not in known]
        if bad:
            raise tokens.error(f"joint {name!r} has unknown channel {bad[0]!r}", f"use {', '.join(known)}")
        if len(set(chans)) != len(chans):
            raise tokens.error(f"joint {name!r} lists a channel twice")
    channels.append(chans)
    while True:
        tok = tokens.next(f"'JOINT', 'End Site' or '}}' closing {name}")
        if tok == "}":
            return
        if tok == "JOINT":
            _parse_joint(tokens, tokens.next("a joint name"), index, names, parents, offsets, channels)
        elif tok == "End":
            tokens.expect("Site")
            end = f"{name}_end"
            names.append(end if end not in names else f"{end}{sum(n.startswith(end) for n in names)}")
            parents.append(index)
            tokens.expect("{")
            tokens.expect("OFFSET")
            offsets.append(np.array([tokens.number(f"the End Site OFFSET of {name}") for _ in range(3)]))
            channels.append(())
            tokens.expect("}")
        else:
            tokens.pos -= 1
            raise tokens.error(f"unexpected {tok!r} in joint {name!r}", "a joint holds OFFSET, CHANNELS, "
                               "then JOINT / End Site blocks and a closing '}'")


def euler_to_matrix(angles_deg: np.ndarray, axes: str) -> np.ndarray:
    """Intrinsic rotations in `axes` order (e.g. "ZYX" → Rz @ Ry @ Rx): `(T, k)` degrees → `(T, 3, 3)`."""
    return Rotation.from_euler(axes.upper(), angles_deg, degrees=True).as_matrix().reshape(-1, 3, 3)


def parse_bvh(text: str, source: str = "<string>") -> BVHClip:
    """Parse BVH `text` into a `BVHClip`; `source` names it in errors. Raises `MotionFileError` if malformed."""
    split = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if split is None:
        raise MotionFileError(source, "no MOTION section", _FIX)
    tokens = _Tokens(text[:split.start()], source)
    if tokens.next("'HIERARCHY'") != "HIERARCHY":
        tokens.pos = 0
        raise tokens.error("does not start with HIERARCHY", "this is not a BVH file; " + _FIX)
    tokens.expect("ROOT")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    _parse_joint(tokens, tokens.next("the root's name"), -1, names, parents, offsets, channels)
    if tokens.peek() is not None:
        raise tokens.error(f"unexpected {tokens.peek()!r} after the skeleton",
                           "the file may hold a second ROOT (several skeletons are not supported) "
                           "or an unbalanced '}'")

    motion = text[split.end():]
    m_frames = re.search(r"Frames:\s*(\S+)", motion)
    m_time = re.search(r"Frame\s+Time:\s*(\S+)", motion)
    if m_frames is None or m_time is None:
        raise MotionFileError(source, "MOTION lacks a 'Frames:' or 'Frame Time:' line", _FIX)
    try:
        n_frames, frame_time = int(m_frames.group(1)), float(m_time.group(1))
    except ValueError:
        raise MotionFileError(source, f"bad Frames {m_frames.group(1)!r} or Frame Time {m_time.group(1)!r}",
                              _FIX) from None
    if n_frames < 1 or not np.isfinite(frame_time) or frame_time <= 0:
        raise MotionFileError(source, f"Frames = {n_frames} and Frame Time = {frame_time}",
                              "a clip needs at least one frame and a positive frame time")
    body = motion[max(m_time.end(), m_frames.end()):]
    try:
        values = np.array(body.split(), dtype=np.float64)
    except ValueError as exc:
        raise MotionFileError(source, f"non-numeric value in the frame data ({exc})", _FIX) from None
    n_channels = sum(len(c) for c in channels)
    if values.size != n_frames * n_channels:
        raise MotionFileError(source, f"frame data holds {values.size} values, but {n_frames} frames x "
                              f"{n_channels} channels need {n_frames * n_channels}",
                              "the file is truncated or its Frames count is wrong; re-export it")
    if not np.isfinite(values).all():
        raise MotionFileError(source, "frame data contains NaN or infinity", "re-export the clip")
    data = values.reshape(n_frames, n_channels)

    n_joints = len(names)
    offsets_arr = np.stack(offsets)
    rotations = np.tile(np.eye(3), (n_frames, n_joints, 1, 1))
    translations = np.tile(offsets_arr, (n_frames, 1, 1))
    col = 0
    for j, chans in enumerate(channels):
        block = data[:, col:col + len(chans)]
        col += len(chans)
        rot_idx = [k for k, c in enumerate(chans) if c in ROTATION_CHANNELS]
        if rot_idx:
            rotations[:, j] = euler_to_matrix(block[:, rot_idx], "".join(chans[k][0] for k in rot_idx))
        pos_idx = {c[0]: k for k, c in enumerate(chans) if c in POSITION_CHANNELS}
        for axis, k in pos_idx.items():
            translations[:, j, "XYZ".index(axis)] = block[:, k]
    return BVHClip(tuple(names), tuple(parents), offsets_arr, tuple(channels), frame_time,
                   translations[:, 0].copy(), rotations, translations, source)


def read_bvh(path: str | Path) -> BVHClip:
    """Read and parse a BVH file; raises `MotionFileError` if it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise MotionFileError(path, "BVH file not found", "check the path")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise MotionFileError(path, f"cannot be read ({exc})", "check its permissions") from exc
    return parse_bvh(text, str(path))


# ---- resampling ------------------------------------------------------------------------------

def resample(clip: BVHClip, fps: float = CORPUS_FPS) -> BVHClip:
    """The clip at `fps` over the same time span: rotations by slerp, positions linearly (no filtering).

    Frame k of the result is at time k / fps from the first frame; the last one at or before the
    clip's end (within 1/1000 of a frame, for frame times the file rounds). An output time within
    1/10000 of a frame of a source frame takes that frame as is, so downsampling by an integer factor
    (120 → 30 fps) keeps every n-th frame exactly.
    """
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    src_t = np.arange(clip.n_frames) * clip.frame_time
    n_out = int(np.floor(clip.duration_s * fps + 1e-3)) + 1  # tolerate frame times rounded in the file
    t = np.minimum(np.arange(n_out) / fps, src_t[-1])
    if clip.n_frames == 1:
        return replace(clip, frame_time=1.0 / fps)
    # source frame index and weight per output time
    lo = np.clip(np.floor(t / clip.frame_time + 1e-9).astype(int), 0, clip.n_frames - 2)
    w = np.clip(t / clip.frame_time - lo, 0.0, 1.0)
    exact = np.abs(w) < _SNAP
    hi_exact = np.abs(w - 1.0) < _SNAP
    translations = clip.translations[lo] * (1 - w)[:, None, None] + clip.translations[lo + 1] * w[:, None, None]
    n_joints = clip.local_rotations.shape[1]
    rotations = np.empty((n_out, n_joints, 3, 3))
    for j in range(n_joints):
        key = Rotation.from_matrix(clip.local_rotations[:, j])
        rotations[:, j] = Slerp(src_t, key)(t).as_matrix()
    # keep source frames bit-exact where an output time falls on one (within _SNAP of a frame)
    rotations[exact] = clip.local_rotations[lo[exact]]
    rotations[hi_exact] = clip.local_rotations[lo[hi_exact] + 1]
    translations[exact] = clip.translations[lo[exact]]
    translations[hi_exact] = clip.translations[lo[hi_exact] + 1]
    return replace(clip, frame_time=1.0 / fps, local_rotations=rotations, translations=translations,
                   root_positions=translations[:, 0].copy())


__all__ = ["BVHClip", "parse_bvh", "read_bvh", "resample", "euler_to_matrix", "CORPUS_FPS",
           "ROTATION_CHANNELS", "POSITION_CHANNELS"]
