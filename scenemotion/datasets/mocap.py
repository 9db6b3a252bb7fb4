"""CMU motion capture for the motion corpus: the clips Debian ships, retargeted onto our body and labelled per frame.

Debian's `assimp-testmodels` package ships two clips of the CMU Graphics Lab Motion Capture Database
in the cgspeed BVH conversion, `/usr/share/assimp/models/BVH/01_01.bvh` and `01_03.bvh` (subject 1 on a
playground: 01_01 eleven standing forward jumps with turns between them, 01_03 walking about and
climbing onto the equipment), with their
provenance in `01_nn.bvh.source.txt`: CMU places no restrictions on the data and the converter none on
the conversion (acknowledge "The data used in this project was obtained from mocap.cs.cmu.edu. The
database was created with funding from NSF EIA-0196217."). `Boxing_Toes.bvh` in the same folder is
skipped: its skeleton (Hips, Ab, Chest, LeftCollar, ...) is not CMU's and no file states where it comes
from or under what licence.

Labels come from the retargeted motion (`label_frames`, thresholds below), at 30 fps:
- `walk`: horizontal root speed, averaged over 0.5 s, above 0.3 m/s;
- `squat`: otherwise, pelvis below 0.6 x its standing height (our rest pelvis height, 0.985 m);
- `stand`: otherwise;
- `unlabelled`, over all of these: frames within 0.4 s of one whose lowest sole is more than 0.10 m
  above the floor (jumps with their crouch and landing, climbing onto, standing on or hanging from
  the equipment). Our scenes have no such supports and the corpus has no jump action, so these frames
  would teach `walk` or `stand` wrongly; walking lifts the lowest sole 4 cm at most.
Runs shorter than 0.3 s are merged into the longer neighbour, so labels do not flicker at thresholds.

The two clips give 60.5 s at 30 fps (`seconds_per_label`; pinned by tests/test_mocap.py):
walk 16.1 s (01_03 1.1 + 15.1 s; 01_01's few are turn-around steps), stand 14.5 s (10.2 + 4.3 s),
squat 0 s (the only deep crouches are the take-offs of jumps, inside `unlabelled`), unlabelled 29.9 s
(11.7 s of jumps + 18.2 s of climbing). Other corpus actions (sit, lie, transitions) do not occur.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenemotion.body.base import BodyModel
from scenemotion.datasets.bvh import CORPUS_FPS, read_bvh
from scenemotion.datasets.retarget import RetargetResult, retarget_cmu
from scenemotion.errors import MotionFileError

DEFAULT_FOLDER = Path("/usr/share/assimp/models/BVH")
DEBIAN_PACKAGE = "assimp-testmodels"
CMU_ACKNOWLEDGEMENT = ("The data used in this project was obtained from mocap.cs.cmu.edu. "
                       "The database was created with funding from NSF EIA-0196217.")
LICENCE = f"CMU Graphics Lab Motion Capture Database: free for research and commercial use. {CMU_ACKNOWLEDGEMENT}"

WALK_SPEED_MPS = 0.3  #: horizontal root speed above this is walking
SPEED_WINDOW_S = 0.5  #: root speed is averaged over this window (centred)
SQUAT_PELVIS_RATIO = 0.6  #: pelvis below this fraction of its standing height is squatting
OFF_FLOOR_M = 0.10  #: lowest sole above this height: off the floor (walking lifts it to 4 cm at most)
OFF_FLOOR_MARGIN_S = 0.4  #: frames this close to an off-floor frame are unlabelled too (take-off, landing)
UNLABELLED = "unlabelled"
MIN_RUN_S = 0.3  #: label runs shorter than this are merged into a neighbour

_CMU_NAME = re.compile(r"^(\d\d)_(\d\d)\.bvh$")


@dataclass(frozen=True)
class MocapClip:
    """A retargeted mocap clip at `fps`, in the corpus's per-frame arrays.

    `local (T, N, 3, 3)` in `bone_names` order, `root (T, 3, 3)`, `transl (T, 3)` metres, `joints (T, J, 3)`
    world positions, `labels (T,)`; `retarget` holds the retargeting report, `licence` the data's terms.
    """

    name: str
    source: str
    fps: float
    bone_names: tuple[str, ...]
    local: np.ndarray
    root: np.ndarray
    transl: np.ndarray
    joints: np.ndarray
    labels: np.ndarray
    retarget: RetargetResult
    licence: str

    @property
    def n_frames(self) -> int:
        return int(self.local.shape[0])


def _runs(values: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of equal values."""
    edges = np.flatnonzero(values[1:] != values[:-1]) + 1
    bounds = np.concatenate([[0], edges, [len(values)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def merge_short_runs(labels: np.ndarray, min_frames: int, keep: tuple[str, ...] = ()) -> np.ndarray:
    """Labels with every run shorter than `min_frames` given to its longer neighbour, until none is left.

    Runs of a label in `keep` are never relabelled (they may still absorb short neighbours).
    """
    labels = labels.copy()
    while True:
        runs = _runs(labels)
        short = [(b - a, k) for k, (a, b) in enumerate(runs) if b - a < min_frames and labels[a] not in keep]
        if not short or len(runs) == 1:
            return labels
        _, k = min(short)
        a, b = runs[k]
        neighbours = [runs[i] for i in (k - 1, k + 1) if 0 <= i < len(runs)]
        na, nb = max(neighbours, key=lambda r: r[1] - r[0])
        labels[a:b] = labels[na]


def label_frames(transl: np.ndarray, soles_z: np.ndarray, fps: float, standing_pelvis_m: float) -> np.ndarray:
    """Per-frame labels (T,) from root positions (T, 3) and the lowest sole height (T,): see the module docstring."""
    n = len(transl)
    window = max(1, int(round(SPEED_WINDOW_S * fps)))
    step = np.zeros(n)
    if n > 1:
        horiz = np.linalg.norm(np.diff(transl[:, :2], axis=0), axis=-1) * fps
        step = np.concatenate([horiz[:1], horiz])
    padded = np.pad(step, (window // 2, window - 1 - window // 2), mode="edge")
    speed = np.convolve(padded, np.ones(window) / window, mode="valid")
    labels = np.where(speed > WALK_SPEED_MPS, "walk",
                      np.where(transl[:, 2] < SQUAT_PELVIS_RATIO * standing_pelvis_m, "squat", "stand")).astype("<U10")
    min_run = max(1, int(round(MIN_RUN_S * fps)))
    labels = merge_short_runs(labels, min_run)
    off = soles_z > OFF_FLOOR_M
    margin = int(round(OFF_FLOOR_MARGIN_S * fps))
    if margin and off.any():
        off = np.convolve(off.astype(float), np.ones(2 * margin + 1), mode="same") > 0
    labels[off] = UNLABELLED
    return merge_short_runs(labels, min_run, keep=(UNLABELLED,))


def find_cmu_files(folder: str | Path = DEFAULT_FOLDER) -> tuple[list[Path], dict[str, str]]:
    """The CMU BVH files of `folder` and, per other BVH file, why it was skipped.

    A CMU file is named `NN_MM.bvh` and has a `NN_nn.bvh.source.txt` beside it stating CMU provenance.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MotionFileError(folder, "mocap folder not found",
                              f"install the Debian package `{DEBIAN_PACKAGE}` (apt-get install {DEBIAN_PACKAGE}) "
                              "or pass the folder that holds the CMU BVH files")
    found, skipped = [], {}
    for path in sorted(folder.glob("*.bvh")):
        match = _CMU_NAME.match(path.name)
        if not match:
            skipped[path.name] = "not named like a CMU clip (NN_MM.bvh); no provenance or licence stated for it"
            continue
        source = folder / f"{match.group(1)}_nn.bvh.source.txt"
        text = source.read_text(errors="replace") if source.is_file() else ""
        if "Carnegie" not in text or "USAGE RIGHTS" not in text:
            skipped[path.name] = f"no CMU provenance in {source.name}"
            continue
        found.append(path)
    return found, skipped


def load_cmu_clips(folder: str | Path = DEFAULT_FOLDER, body: BodyModel | None = None,
                   fps: float = CORPUS_FPS) -> list[MocapClip]:
    """Every CMU clip in `folder`, retargeted onto `body` (default: Anny lowres) at `fps` and labelled per frame.

    A missing folder raises `MotionFileError` naming the Debian package `assimp-testmodels`.
    Deterministic: no random choices.
    """
    if body is None:
        from scenemotion.body import load_body

        body = load_body("anny", "lowres")
    files, _ = find_cmu_files(folder)
    if not files:
        raise MotionFileError(folder, "holds no CMU BVH clips (NN_MM.bvh with NN_nn.bvh.source.txt)",
                              f"install the Debian package `{DEBIAN_PACKAGE}` or pass the folder of CMU BVH files")
    standing = float(body.rest_transl[2])
    clips = []
    for path in files:
        result = retarget_cmu(read_bvh(path), body, fps)
        labels = label_frames(result.transl, result.lowest_sole_z, result.fps, standing)
        clips.append(MocapClip(
            name=f"cmu_{path.stem}", source=str(path), fps=result.fps, bone_names=tuple(body.bone_names),
            local=result.local, root=result.root, transl=result.transl, joints=result.joints, labels=labels,
            retarget=result, licence=LICENCE))
    return clips


def seconds_per_label(clips: list[MocapClip]) -> dict[str, float]:
    """Total seconds of each label over `clips` (frames / fps), largest first."""
    totals: dict[str, float] = {}
    for clip in clips:
        names, counts = np.unique(clip.labels, return_counts=True)
        for name, count in zip(names, counts):
            totals[str(name)] = totals.get(str(name), 0.0) + float(count) / clip.fps
    return dict(sorted(totals.items(), key=lambda kv: -kv[1]))


__all__ = ["MocapClip", "load_cmu_clips", "find_cmu_files", "label_frames", "merge_short_runs", "seconds_per_label",
           "DEFAULT_FOLDER", "DEBIAN_PACKAGE", "CMU_ACKNOWLEDGEMENT", "WALK_SPEED_MPS", "SQUAT_PELVIS_RATIO"]
