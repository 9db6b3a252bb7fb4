"""`motion.bvh` (issue 17) read back by our BVH reader and by the independent `bvhio` package: the joints of
the populate output's npz, after the documented axis mapping (z-up (x, y, z) → y-up (x, z, −y))."""

from __future__ import annotations

import numpy as np
import pytest
from test_skinned_export import SAMPLE, exported

from scenemotion.body import load_body
from scenemotion.datasets.bvh import read_bvh
from scenemotion.render.bvh_export import write_bvh
from scenemotion.render.skinned import rig_from_body

Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return exported(tmp_path_factory) / SAMPLE


@pytest.fixture(scope="module")
def npz(sample) -> dict:
    with np.load(sample / "motion.npz") as z:
        return {k: z[k] for k in z.files}


def test_our_reader_gives_the_npz_joints_within_1mm_at_30_fps(sample, npz) -> None:
    clip = read_bvh(sample / "motion.bvh")
    assert clip.n_frames == len(npz["transl"]) and abs(clip.fps - 30.0) < 1e-4
    pos, _ = clip.forward_kinematics()
    names = [str(n) for n in npz["joint_names"]]
    assert clip.joint_names[0] == "root" and set(names) <= set(clip.joint_names)
    got = pos[:, [clip.index(n) for n in names]]
    err = np.linalg.norm(got - npz["joints"] @ Z_TO_Y.T, axis=-1)
    assert err.max() < 1e-3, f"max joint error {err.max() * 1e3:.3f} mm"
    # y-up, as BVH tools expect: the standing body's head is above its pelvis along +Y
    last = -1
    assert got[last, names.index("head"), 1] > got[last, 0, 1] + 0.4
    assert clip.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")


def test_bvhio_reads_the_same_joint_positions_within_1mm(sample, npz) -> None:
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(sample / "motion.bvh"))
    joints = {j.Name: j for j, _, _ in root.layout()}
    names = [str(n) for n in npz["joint_names"]]
    ref = npz["joints"] @ Z_TO_Y.T
    frames = range(0, len(ref), 7)
    worst = 0.0
    for f in frames:
        root.loadPose(f)
        got = np.array([list(joints[n].PositionWorld) for n in names])
        worst = max(worst, float(np.linalg.norm(got - ref[f], axis=-1).max()))
    assert worst < 1e-3, f"max joint error {worst * 1e3:.3f} mm"


def test_the_same_motion_gives_the_same_bytes(sample, npz, tmp_path) -> None:
    rig = rig_from_body(load_body("anny", "lowres"))
    again = write_bvh(tmp_path / "again.bvh", rig, npz["pose"], npz["global_orient"], npz["transl"], 30.0)
    assert again.read_bytes() == (sample / "motion.bvh").read_bytes()
    text = again.read_text()
    assert text.startswith("HIERARCHY\nROOT root\n") and "Frame Time: 0.03333333" in text
    # every leaf joint ends in an End Site with a bone length (toe tip, fingertip, head top)
    assert text.count("End Site") == sum(1 for j in range(38) if j not in rig.parents[1:])
