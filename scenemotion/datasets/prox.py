"""PROX reader: people fitted in scanned rooms (PROXD SMPL-X fittings) as corpus tracks in our world frame.

For users who hold the PROX dataset under its own licence (scenemotion ships and downloads none of it).
Expected layout (that of the PROX release):

    <root>/scenes/<scene>.ply                               scene scan
    <root>/cam2world/<scene>.json                           4 x 4 camera-to-world matrix (nested lists)
    <root>/PROXD/<scene>_<subject>_<seq>/results/<frame>/000.pkl   SMPL-X fit of one frame
    <root>/PROXD/<recording>/labels.json                    optional, ours: action frame ranges

Frames are named like `s001_frame_00042__00.00.01.362`; the number after `frame_` orders them (the
Kinect records at 30 fps; frames whose fit is missing leave gaps, kept in `frame_numbers`).
Each `000.pkl` holds SMPL-X parameters as (1, k) arrays: `transl`, `global_orient` and `body_pose`
(axis-angle, 63 values), `betas`, hands (PCA), jaw, eyes, expression, and PROX's `pose_embedding`
(its VPoser latent). `body_pose` is required: a fit with only `pose_embedding` cannot be decoded here
without VPoser.

Frames, as we assume them (and as PROX's own viewer uses them): the fits are in the Kinect colour
camera's frame (x right, y down, z forward); `cam2world` maps them into the scene scan's frame, which
is z-up metres with the floor near the scan's lowest z (not at 0). We take that frame as ours as is:
no axis change, no shift. Pickles are read with a restricted unpickler that builds numpy arrays only.

The output follows the SMPL-X adapter (`scenemotion.body.smplx_adapter`): `local (T, 21, 3, 3)` are the
21 body joints' rotations in our world-aligned axes (`C R C^T`, `C` = `SMPLX_TO_WORLD`), `root (T, 3, 3)`
the orientation of an upright z-up body, `transl (T, 3)` the pelvis in the world, so that
`SMPLXBody(model_path, betas=track.mean_betas).forward_rotmats(local, root, transl)` reproduces PROX's
body in the scene (hands take the mean pose; face and hands of the fit are dropped).
"""

from __future__ import annotations

import json
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from scenemotion.errors import MotionFileError

if TYPE_CHECKING:
    from scenemotion.body.smplx_adapter import SMPLXBody
    from scenemotion.geometry.scene import Scene

FPS = 30.0  #: Kinect frame rate of the PROX recordings
UNLABELLED = "unlabelled"
#: labels a `labels.json` may use: the corpus's actions and transitions
CORPUS_LABELS = ("walk", "stand", "sit", "lie", "squat", "stand_to_sit", "sit_to_stand", "stand_to_lie",
                 "lie_to_sit", "stand_to_squat", "squat_to_stand")
LABELS_HELP = ('labels.json is a list of {"label": <action>, "start": <first frame number>, "end": '
               '<frame number after the last>}, frame numbers as in the frame folder names')

_FRAME_NUMBER = re.compile(r"frame_(\d+)")
_RECORDING = re.compile(r"^(?P<scene>[^_]+)_(?P<subject>[^_]+)_(?P<seq>[^_]+)$")


@dataclass(frozen=True)
class ProxTrack:
    """One PROX recording in our world frame, posed through the SMPL-X adapter's convention.

    `local (T, 21, 3, 3)` in `bone_names` order (SMPL-X body joints), `root (T, 3, 3)`, `transl (T, 3)`
    pelvis positions (m), `betas (T, B)` per-frame shape fits, `labels (T,)`, `frame_numbers (T,)`.
    """

    scene: str
    recording: str
    subject: str
    sequence: str
    scene_path: Path
    fps: float
    bone_names: tuple[str, ...]
    frame_names: tuple[str, ...]
    frame_numbers: np.ndarray
    local: np.ndarray
    root: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    labels: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.local.shape[0])

    @property
    def mean_betas(self) -> np.ndarray:
        """(B,) the recording's average shape, to build one `SMPLXBody` for the whole track."""
        return self.betas.mean(0)


class _ArrayUnpickler(pickle.Unpickler):
    """Unpickles plain containers and numpy arrays only; anything else is refused."""

    _ALLOWED = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
                ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
                ("numpy", "ndarray"), ("numpy", "dtype"), ("collections", "OrderedDict"),
                ("_codecs", "encode")}  # protocol-2 pickles written by Python 3 store bytes through it

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name}")


def read_fit(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of one PROXD `000.pkl` (float64); raises `MotionFileError` if unreadable or without `body_pose`."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = _ArrayUnpickler(f, encoding="latin1").load()
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError, TypeError) as exc:
        raise MotionFileError(path, f"unreadable PROXD fit ({type(exc).__name__}: {exc})",
                              "re-extract the PROXD archive; only pickles of numpy arrays are read") from exc
    if not isinstance(data, dict):
        raise MotionFileError(path, f"holds a {type(data).__name__}, not a dict of SMPL-X parameters",
                              "use the 000.pkl files of PROXD")
    if "body_pose" not in data:
        if "pose_embedding" in data:
            raise MotionFileError(path, "has only a VPoser `pose_embedding`, no `body_pose`",
                                  "VPoser is needed: decode the embedding with VPoser v1.0 (human_body_prior) into "
                                  "axis-angle `body_pose` (1, 63) and save it in the pickle")
        raise MotionFileError(path, "has no `body_pose`", "use PROXD fits with SMPL-X body_pose (1, 63)")
    missing = [k for k in ("transl", "global_orient", "betas") if k not in data]
    if missing:
        raise MotionFileError(path, f"lacks SMPL-X parameters {missing}", "use complete PROXD fits")
    out = {str(k): np.asarray(v, dtype=np.float64).reshape(1, -1) for k, v in data.items()
           if (isinstance(v, np.ndarray) or np.isscalar(v)) and np.issubdtype(np.asarray(v).dtype, np.number)}
    shapes = {"transl": 3, "global_orient": 3, "body_pose": 63}
    bad = {k: out[k].shape[1] for k, n in shapes.items() if out[k].shape[1] != n}
    if bad:
        raise MotionFileError(path, f"parameters of the wrong size {bad}", "expected transl 3, global_orient 3, "
                              "body_pose 63 (21 SMPL-X body joints, axis-angle)")
    if not all(np.isfinite(out[k]).all() for k in (*shapes, "betas")):
        raise MotionFileError(path, "parameters contain NaN or infinity", "drop this frame's fit")
    return out


def read_cam2world(root: str | Path, scene: str) -> np.ndarray:
    """(4, 4) camera-to-world transform of `scene` from `cam2world/<scene>.json`."""
    path = Path(root) / "cam2world" / f"{scene}.json"
    if not path.is_file():
        raise MotionFileError(path, f"no camera-to-world transform for scene {scene!r}",
                              "copy PROX's cam2world folder next to PROXD")
    try:
        m = np.asarray(json.loads(path.read_text()), dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise MotionFileError(path, f"not a JSON 4 x 4 matrix ({exc})", "restore the file from PROX") from exc
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise MotionFileError(path, f"holds an array of shape {m.shape}, not a finite 4 x 4 matrix",
                              "restore the file from PROX")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise MotionFileError(path, "its rotation part is not a rotation", "restore the file from PROX")
    return m


def list_recordings(root: str | Path) -> list[str]:
    """Names of the recordings under `<root>/PROXD` (folders named `<scene>_<subject>_<seq>`), sorted."""
    proxd = Path(root) / "PROXD"
    if not proxd.is_dir():
        raise MotionFileError(proxd, "no PROXD folder", "pass the PROX root that holds scenes/, cam2world/ and PROXD/")
    return sorted(p.name for p in proxd.iterdir() if p.is_dir() and _RECORDING.match(p.name))


def _read_labels(path: Path, frame_numbers: np.ndarray) -> np.ndarray:
    labels = np.full(len(frame_numbers), UNLABELLED, dtype="<U16")
    if not path.is_file():
        return labels
    try:
        entries = json.loads(path.read_text())
        ranges = [(str(e["label"]), int(e["start"]), int(e["end"])) for e in entries]
    except (ValueError, TypeError, KeyError) as exc:
        raise MotionFileError(path, f"malformed labels ({type(exc).__name__}: {exc})", LABELS_HELP) from exc
    for label, start, end in ranges:
        if label not in CORPUS_LABELS:
            raise MotionFileError(path, f"unknown label {label!r}", f"use one of: {', '.join(CORPUS_LABELS)}")
        if end <= start:
            raise MotionFileError(path, f"empty range {start}..{end} for {label!r}", LABELS_HELP)
        labels[(frame_numbers >= start) & (frame_numbers < end)] = label
    return labels


def _frame_number(name: str, fallback: int) -> int:
    m = _FRAME_NUMBER.search(name)
    return int(m.group(1)) if m else fallback


def _smplx_pelvis(body: SMPLXBody, betas: np.ndarray) -> np.ndarray:
    """(T, 3) rest pelvis J0(betas) of the SMPL-X model in its own frame (before `transl`)."""
    layer = body.layer
    n = layer.num_betas
    b = np.zeros((len(betas), n))
    k = min(n, betas.shape[1])
    b[:, :k] = betas[:, :k]
    with torch.no_grad():
        out = layer(betas=torch.as_tensor(b, dtype=body.dtype))
    return out.joints[:, 0].double().cpu().numpy()


def read_recording(root: str | Path, recording: str, body: SMPLXBody) -> ProxTrack:
    """One recording as a `ProxTrack`; `body` is an `SMPLXBody` (its model gives the pelvis for each frame's betas)."""
    from scenemotion.body.pose_code import axis_angle_to_rotmat
    from scenemotion.body.smplx_adapter import SMPLX_TO_WORLD

    root = Path(root)
    match = _RECORDING.match(recording)
    if not match:
        raise MotionFileError(root / "PROXD" / recording, "recording folder not named <scene>_<subject>_<seq>",
                              "keep PROX's recording names, e.g. BasementSittingBooth_00142_01")
    scene = match["scene"]
    scene_path = root / "scenes" / f"{scene}.ply"
    if not scene_path.is_file():
        raise MotionFileError(scene_path, f"scene mesh of recording {recording!r} not found",
                              "copy PROX's scenes folder next to PROXD")
    results = root / "PROXD" / recording / "results"
    fits = sorted(results.glob("*/000.pkl")) if results.is_dir() else []
    if not fits:
        raise MotionFileError(results, "no fits (<frame>/000.pkl)", "extract the recording's PROXD archive here")
    numbered = sorted((_frame_number(p.parent.name, i), p.parent.name, p) for i, p in enumerate(fits))
    frame_numbers = np.array([n for n, _, _ in numbered])
    if len(np.unique(frame_numbers)) != len(frame_numbers):
        raise MotionFileError(results, "two frame folders share a frame number", "remove the duplicate fits")
    params = [read_fit(p) for _, _, p in numbered]

    def stack(key: str) -> np.ndarray:
        return np.concatenate([p[key] for p in params])

    n_betas = min(p["betas"].shape[1] for p in params)
    betas = np.concatenate([p["betas"][:, :n_betas] for p in params])
    cam2world = read_cam2world(root, scene)
    r_cw, t_cw = cam2world[:3, :3], cam2world[:3, 3]
    c = SMPLX_TO_WORLD.double().numpy()
    g = axis_angle_to_rotmat(torch.as_tensor(stack("global_orient"))).numpy()  # (T, 3, 3), camera frame
    pose = axis_angle_to_rotmat(torch.as_tensor(stack("body_pose").reshape(-1, 21, 3))).numpy()
    pelvis_cam = _smplx_pelvis(body, betas) + stack("transl")  # SMPL-X rotates about J0, then adds transl
    return ProxTrack(
        scene=scene, recording=recording, subject=match["subject"], sequence=match["seq"], scene_path=scene_path,
        fps=FPS, bone_names=tuple(body.bone_names), frame_names=tuple(n for _, n, _ in numbered),
        frame_numbers=frame_numbers, local=c @ pose @ c.T, root=r_cw @ g @ c.T, transl=pelvis_cam @ r_cw.T + t_cw,
        betas=betas, labels=_read_labels(root / "PROXD" / recording / "labels.json", frame_numbers))


def load_prox(root: str | Path, body: SMPLXBody, recordings: list[str] | None = None) -> list[ProxTrack]:
    """Every recording under `<root>/PROXD` (or those named) as `ProxTrack`s, through the SMPL-X `body`."""
    names = list_recordings(root) if recordings is None else list(recordings)
    if not names:
        raise MotionFileError(Path(root) / "PROXD", "holds no recordings (<scene>_<subject>_<seq> folders)",
                              "extract PROXD archives into it")
    return [read_recording(root, name, body) for name in names]


def load_prox_scene(track_or_path: ProxTrack | str | Path) -> Scene:
    """The scene scan of a track (or a `.ply` path), loaded z-up as PROX stores it."""
    from scenemotion.geometry.scene import load_scene

    path = track_or_path.scene_path if isinstance(track_or_path, ProxTrack) else Path(track_or_path)
    return load_scene(path, up="z")


__all__ = ["ProxTrack", "read_fit", "read_cam2world", "list_recordings", "read_recording", "load_prox",
           "load_prox_scene", "FPS", "CORPUS_LABELS", "UNLABELLED"]
