"""PROX reader on a tiny folder in the PROX layout: fabricated SMPL-X model, 2 recordings x 3 frames, a box room."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from smplx_model import fabricate_smplx_npz

from scenemotion.body import pose_code
from scenemotion.datasets.prox import CORPUS_LABELS, list_recordings, load_prox, load_prox_scene, read_fit
from scenemotion.errors import MotionFileError

smplx = pytest.importorskip("smplx")

RECORDINGS = ("Box_00001_01", "Box_00002_03")


def random_fit(rng: np.random.Generator, betas: np.ndarray) -> dict[str, np.ndarray]:
    """One frame's PROXD pickle content: float32 (1, k) arrays, as PROX writes them."""
    f32 = np.float32
    return {
        "transl": rng.normal(0, 0.5, (1, 3)).astype(f32), "global_orient": rng.normal(0, 1.0, (1, 3)).astype(f32),
        "body_pose": rng.normal(0, 0.3, (1, 63)).astype(f32), "betas": betas.astype(f32)[None],
        "pose_embedding": rng.normal(size=(1, 32)).astype(f32), "left_hand_pose": np.zeros((1, 12), f32),
        "right_hand_pose": np.zeros((1, 12), f32), "jaw_pose": np.zeros((1, 3), f32),
        "leye_pose": np.zeros((1, 3), f32), "reye_pose": np.zeros((1, 3), f32),
        "expression": np.zeros((1, 10), f32), "camera_rotation": np.eye(3, dtype=f32)[None],
        "camera_translation": np.zeros((1, 3), f32),
    }


@pytest.fixture(scope="module")
def prox_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("prox")
    (root / "scenes").mkdir()
    room = trimesh.util.concatenate([trimesh.creation.box([4, 3, 0.1]).apply_translation([2, 1.5, 0.25]),
                                     trimesh.creation.box([0.5, 0.5, 0.45]).apply_translation([1, 1, 0.5])])
    room.export(root / "scenes" / "Box.ply")
    (root / "cam2world").mkdir()
    rot = pose_code.random_rotmat((), seed=3, dtype=torch.float64).numpy()
    cam2world = np.eye(4)
    cam2world[:3, :3], cam2world[:3, 3] = rot, [1.5, -0.7, 1.2]
    (root / "cam2world" / "Box.json").write_text(json.dumps(cam2world.tolist()))
    rng = np.random.default_rng(7)
    for rec in RECORDINGS:
        betas = rng.normal(0, 1, 10)
        for frame in (3, 1, 2):  # written out of order; read in frame order
            folder = root / "PROXD" / rec / "results" / f"s001_frame_{frame:05d}__00.00.00.{frame * 33:03d}"
            folder.mkdir(parents=True)
            with (folder / "000.pkl").open("wb") as f:
                pickle.dump(random_fit(rng, betas), f, protocol=2)
    labels = [{"label": "sit", "start": 2, "end": 4}]
    (root / "PROXD" / RECORDINGS[1] / "labels.json").write_text(json.dumps(labels))
    (root / "smplx").mkdir()
    fabricate_smplx_npz(root / "smplx" / "SMPLX_NEUTRAL.npz")
    return root


@pytest.fixture(scope="module")
def smplx_body(prox_root: Path):
    from scenemotion.body import load_body

    return load_body("smplx", model_path=prox_root / "smplx")


def test_recordings_are_read_in_frame_order_with_their_labels(prox_root: Path, smplx_body):
    assert list_recordings(prox_root) == list(RECORDINGS)
    tracks = load_prox(prox_root, smplx_body)
    assert [(t.scene, t.subject, t.sequence) for t in tracks] == [("Box", "00001", "01"), ("Box", "00002", "03")]
    for t in tracks:
        assert t.n_frames == 3 and list(t.frame_numbers) == [1, 2, 3] and t.fps == 30.0
        assert t.local.shape == (3, 21, 3, 3) and t.root.shape == (3, 3, 3) and t.transl.shape == (3, 3)
        assert t.bone_names == smplx_body.bone_names and t.scene_path == prox_root / "scenes" / "Box.ply"
        assert t.frame_names[0].startswith("s001_frame_00001")
    assert list(tracks[0].labels) == ["unlabelled"] * 3
    assert list(tracks[1].labels) == ["unlabelled", "sit", "sit"]


def test_tracks_reproduce_prox_bodies_in_the_scene_through_the_adapter(prox_root: Path):
    """Our (local, root, transl) through SMPLXBody = smplx's own body from the camera-frame fit, moved by cam2world."""
    from scenemotion.body import load_body

    cam2world = np.array(json.loads((prox_root / "cam2world" / "Box.json").read_text()))
    for track in load_prox(prox_root, load_body("smplx", model_path=prox_root / "smplx")):
        body = load_body("smplx", model_path=prox_root / "smplx", betas=torch.as_tensor(track.mean_betas))
        with torch.no_grad():
            ours = body.forward_rotmats(*(torch.as_tensor(a, dtype=torch.float32)
                                          for a in (track.local, track.root, track.transl))).vertices.double()
        layer = smplx.SMPLX(str(prox_root / "smplx" / "SMPLX_NEUTRAL.npz"), use_pca=False, num_betas=10,
                            batch_size=3)  # axis-angle API; zero hand pose = the mean hands the adapter uses
        fits = [read_fit(prox_root / "PROXD" / track.recording / "results" / n / "000.pkl")
                for n in track.frame_names]
        cat = {k: torch.as_tensor(np.concatenate([f[k] for f in fits]), dtype=torch.float32)
               for k in ("transl", "global_orient", "body_pose", "betas")}
        with torch.no_grad():
            ref = layer(**cat).vertices.double().numpy()  # camera frame
        world = ref @ cam2world[:3, :3].T + cam2world[:3, 3]
        assert np.abs(ours.numpy() - world).max() < 1e-4
        # the pose code of a frame is the SMPL-X body pose, conjugated into our world-aligned axes
        c = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        aa = pose_code.rotmat_to_axis_angle(torch.as_tensor(c.T @ track.local[0] @ c)).numpy().reshape(-1)
        np.testing.assert_allclose(aa, fits[0]["body_pose"][0], atol=1e-5)


def test_scene_loads_z_up_as_prox_stores_it(prox_root: Path, smplx_body):
    track = load_prox(prox_root, smplx_body, recordings=[RECORDINGS[0]])[0]
    scene = load_prox_scene(track)
    assert scene.vertices[:, 2].min() == pytest.approx(0.2) and scene.vertices[:, 2].max() == pytest.approx(0.725)


def _copy_tree(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_only_vpose_embeddings_say_vposer_is_needed(prox_root: Path, tmp_path: Path, smplx_body):
    root = _copy_tree(prox_root, tmp_path / "prox")
    pkl = next((root / "PROXD" / RECORDINGS[0] / "results").glob("*/000.pkl"))
    with pkl.open("rb") as f:
        data = pickle.load(f)
    del data["body_pose"]
    with pkl.open("wb") as f:
        pickle.dump(data, f)
    with pytest.raises(MotionFileError, match="VPoser is needed") as info:
        load_prox(root, smplx_body)
    assert str(pkl) in str(info.value)


def test_bad_layouts_raise_clear_errors(prox_root: Path, tmp_path: Path, smplx_body):
    with pytest.raises(MotionFileError, match="no PROXD folder"):
        load_prox(tmp_path, smplx_body)
    root = _copy_tree(prox_root, tmp_path / "prox")
    (root / "PROXD" / RECORDINGS[1] / "labels.json").write_text(json.dumps([{"label": "dance", "start": 0, "end": 2}]))
    with pytest.raises(MotionFileError, match="unknown label 'dance'"):
        load_prox(root, smplx_body, recordings=[RECORDINGS[1]])
    os.remove(root / "cam2world" / "Box.json")
    with pytest.raises(MotionFileError, match="cam2world"):
        load_prox(root, smplx_body, recordings=[RECORDINGS[0]])
    assert "sit" in CORPUS_LABELS


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_pickles_that_are_not_plain_arrays_are_refused(tmp_path: Path):
    path = tmp_path / "000.pkl"
    with path.open("wb") as f:
        pickle.dump({"body_pose": _Evil()}, f)
    with pytest.raises(MotionFileError, match="refusing to unpickle"):
        read_fit(path)
