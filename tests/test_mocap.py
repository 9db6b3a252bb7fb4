"""BVH parsing, resampling, CMU retargeting onto Anny and the labelled mocap clips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from scenemotion.datasets.bvh import parse_bvh, read_bvh, resample
from scenemotion.datasets.mocap import (
    DEFAULT_FOLDER,
    find_cmu_files,
    label_frames,
    load_cmu_clips,
    merge_short_runs,
    seconds_per_label,
)
from scenemotion.datasets.retarget import (
    CMU_TO_WORLD,
    CMU_UNIT_M,
    cmu_height_m,
    cmu_positions_m,
    drop_reference_frame,
    retarget_cmu,
    tracking_errors,
)
from scenemotion.errors import MotionFileError

# Two joints and an end site; tabs, blank lines, CRLF and odd spacing on purpose. The root's rotation
# channels are in Z X Y order, the knee's in X Y Z order.
SMALL_BVH = (
    "HIERARCHY\r\nROOT   Hips\n{\n\tOFFSET 0.0 0.0 0.0\n\tCHANNELS 6 Xposition Yposition Zposition "
    "Zrotation Xrotation Yrotation\n\n\tJOINT Knee\n\t{\n\t\tOFFSET 1 0 0\n\t\tCHANNELS 3 Xrotation Yrotation "
    "Zrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 -1 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 3\n"
    "Frame Time:\t0.5\n"
    "0 0 0  0 0 0  0 0 0\n"
    "10 20 30   0 0 90   0 0 90\n"
    "1 2 3   30 45 0   0 0 0  \n"
)


def test_small_bvh_parses_with_end_site_and_known_forward_kinematics():
    clip = parse_bvh(SMALL_BVH)
    assert clip.joint_names == ("Hips", "Knee", "Knee_end") and clip.parents == (-1, 0, 1)
    assert clip.channels[0][3:] == ("Zrotation", "Xrotation", "Yrotation") and clip.channels[2] == ()
    assert clip.n_frames == 3 and clip.frame_time == 0.5 and clip.fps == 2.0
    pos, _ = clip.forward_kinematics()
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [1, 0, 0], [1, -1, 0]], atol=1e-12)
    # frame 1: root at (10, 20, 30) turned +90° about y (x -> -z); the knee turned +90° about z (-y -> +x)
    np.testing.assert_allclose(pos[1], [[10, 20, 30], [10, 20, 29], [10, 20, 28]], atol=1e-12)
    # frame 2: intrinsic Z then X, i.e. R = Rz(30) @ Rx(45)
    r = Rotation.from_euler("ZX", [30, 45], degrees=True).as_matrix()
    np.testing.assert_allclose(clip.local_rotations[2, 0], r, atol=1e-12)
    np.testing.assert_allclose(pos[2, 2], [1, 2, 3] + r @ [1, -1, 0], atol=1e-12)
    np.testing.assert_allclose(clip.root_positions[2], [1, 2, 3])


@pytest.mark.parametrize("broken, match", [
    (SMALL_BVH.replace("MOTION", "MOTON"), "no MOTION section"),
    (SMALL_BVH.replace("HIERARCHY", "HIERARCHIE"), "does not start with HIERARCHY"),
    (SMALL_BVH.replace("\t\t}\n\t}\n}", "\t\t}\n\t}"), "file ends where"),
    (SMALL_BVH.replace("Zrotation\n\t\tEnd", "Wrotation\n\t\tEnd"), "unknown channel 'Wrotation'"),
    (SMALL_BVH.replace("OFFSET 1 0 0", "OFFSET 1 zero 0"), "expected a number"),
    (SMALL_BVH.replace("Frames: 3", "Frames: 4"), "holds 27 values, but 4 frames x 9 channels need 36"),
    (SMALL_BVH.replace("1 2 3   30", "1 2 3   nan"), "NaN"),
    (SMALL_BVH.replace("0.5", "-1"), "positive frame time"),
])
def test_malformed_bvh_raises_a_motion_file_error_naming_the_file(broken, match):
    with pytest.raises(MotionFileError, match=match) as info:
        parse_bvh(broken, source="broken.bvh")
    assert str(info.value).startswith("broken.bvh: ") and info.value.fix


def test_missing_bvh_file_says_so(tmp_path: Path):
    with pytest.raises(MotionFileError, match="not found"):
        read_bvh(tmp_path / "nothing.bvh")


def _spinning_clip(fps: float, seconds: float) -> str:
    """A root moving along x at 1 unit/s and turning about y at 90°/s (uniform motion: slerp is exact)."""
    n = int(round(seconds * fps)) + 1
    t = np.arange(n) / fps
    rows = "\n".join(f"{x:.9f} 0 0 {a:.9f}" for x, a in zip(t, 90 * t))
    return (f"HIERARCHY\nROOT R\n{{\nOFFSET 0 0 0\nCHANNELS 4 Xposition Yposition Zposition Yrotation\n"
            f"End Site\n{{\nOFFSET 0 0 1\n}}\n}}\nMOTION\nFrames: {n}\nFrame Time: {1 / fps:.9f}\n{rows}\n")


def test_resampling_keeps_every_fourth_frame_from_120_fps_and_slerps_from_25():
    fast = parse_bvh(_spinning_clip(120, 1.0))
    slow = resample(fast, 30)
    assert slow.n_frames == 31 and slow.fps == pytest.approx(30)
    np.testing.assert_allclose(slow.local_rotations, fast.local_rotations[::4], atol=1e-9)
    up = resample(parse_bvh(_spinning_clip(25, 1.0)), 30)
    t = np.arange(up.n_frames) / 30
    expected = Rotation.from_euler("Y", 90 * t[:, None], degrees=True).as_matrix()
    np.testing.assert_allclose(up.local_rotations[:, 0], expected, atol=1e-6)
    np.testing.assert_allclose(up.root_positions[:, 0], t, atol=1e-6)


# ---- CMU clips shipped by Debian ---------------------------------------------------------------

@pytest.fixture(scope="module")
def cmu_folder() -> Path:
    if not DEFAULT_FOLDER.is_dir():
        pytest.skip(f"{DEFAULT_FOLDER} absent: install the Debian package assimp-testmodels")
    return DEFAULT_FOLDER


@pytest.fixture(scope="module")
def clips(cmu_folder, body):
    return load_cmu_clips(cmu_folder, body)


def test_only_the_cmu_clips_are_used(clips, cmu_folder):
    files, skipped = find_cmu_files(cmu_folder)
    assert [f.name for f in files] == ["01_01.bvh", "01_03.bvh"]
    assert "Boxing_Toes.bvh" in skipped
    assert [c.name for c in clips] == ["cmu_01_01", "cmu_01_03"] and all("mocap.cs.cmu.edu" in c.licence for c in clips)


def test_cmu_units_give_an_adult_and_the_reference_frame_is_dropped(cmu_folder):
    clip = read_bvh(cmu_folder / "01_01.bvh")
    pos, _ = clip.forward_kinematics()
    head_top = pos[0, clip.index("Head_end"), 1]  # frame 0: T-pose reference standing on the file's floor y = 0
    assert 1.45 < head_top * CMU_UNIT_M < 1.95 and head_top * 0.0254 < 1.0
    assert drop_reference_frame(clip).n_frames == clip.n_frames - 1
    assert drop_reference_frame(drop_reference_frame(clip)).n_frames == clip.n_frames - 1


def test_our_joints_follow_the_cmu_joints(clips, body):
    for clip in clips:
        r = clip.retarget
        assert r.fps == 30.0 and clip.local.shape == (clip.n_frames, 37, 3, 3)
        # limbs point exactly along CMU's (checked against CMU's own forward kinematics)
        assert r.direction_error_deg < 0.5
        # height-normalised joint distance, measured 11.8 / 10.7 cm: about what the proportions cost in the
        # rest pose (11.9 cm), well under a body that keeps its rest pose on the same path (16.1 / 23.1 cm)
        assert r.error_m < 0.14 and r.error_rest_m == pytest.approx(0.119, abs=0.005)
        # with the constant proportion offsets removed, measured 1.4 / 3.2 cm (still body: 8.9 / 18.4 cm)
        assert r.motion_error_m < 0.05
        # the joints come from posing the body with the returned rotations
        with torch.no_grad():
            out = body.forward_rotmats(torch.as_tensor(clip.local[:50], dtype=torch.float32),
                                       torch.as_tensor(clip.root[:50], dtype=torch.float32),
                                       torch.as_tensor(clip.transl[:50], dtype=torch.float32))
        np.testing.assert_allclose(out.joints.numpy(), clip.joints[:50], atol=1e-4)


def test_the_bound_lies_between_what_proportions_cost_and_a_motionless_body(clips, body, cmu_folder):
    # a body that keeps the rest pose while following the same root path tracks CMU's joints far worse
    for clip, name in zip(clips, ("01_01", "01_03")):
        bvh = read_bvh(cmu_folder / f"{name}.bvh")
        cmu = cmu_positions_m(bvh)
        assert len(cmu) == clip.n_frames
        eye = torch.eye(3).expand(clip.n_frames, 37, 3, 3)
        with torch.no_grad():
            still = body.forward_rotmats(eye, torch.as_tensor(clip.root, dtype=torch.float32),
                                         torch.as_tensor(clip.transl, dtype=torch.float32)).joints.double().numpy()
        dist, motion = tracking_errors(body, still, clip.root, cmu, bvh.joint_names, cmu_height_m(bvh))
        assert motion.mean() > 0.08 > 0.05 > clip.retarget.motion_error_m  # measured 8.9 / 18.4 cm
        assert dist.mean() > 0.15 > 0.14 > clip.retarget.error_m  # measured 16.1 / 23.1 cm
        ours = tracking_errors(body, clip.joints, clip.root, cmu, bvh.joint_names, cmu_height_m(bvh))
        assert ours[0].mean() == pytest.approx(clip.retarget.error_m)


def test_retargeted_clips_are_upright_walk_forward_and_bend_knees_forward(clips, body):
    names = body.joint_names
    for clip in clips:
        facing = -clip.root[:, :, 1]  # the body faces −Y at rest
        assert np.median(facing[:, 2]) < 0.2 and np.median(clip.root[:, 2, 2]) > 0.9  # upright most of the time
        # moving fast (walking in 01_03, jumping in 01_01), the body heads where it faces
        vel = np.gradient(clip.transl[:, :2], axis=0) * clip.fps
        speed = np.linalg.norm(vel, axis=1)
        cos = (vel * facing[:, :2]).sum(1) / (speed * np.linalg.norm(facing[:, :2], axis=1))
        assert np.median(cos[speed > 0.5]) > 0.8
        for s in "LR":
            hip, knee, ankle = (clip.joints[:, names.index(f"{n}.{s}")] for n in ("upperleg01", "lowerleg01", "foot"))
            bent = np.linalg.norm(ankle - hip, axis=1) < 0.85
            forward = ((knee - (hip + ankle) / 2) * facing).sum(1)
            assert (forward[bent] > 0).mean() > 0.95


def test_feet_stand_on_the_floor_and_no_joint_is_too_fast(clips):
    for clip in clips:
        sole = clip.retarget.lowest_sole_z
        assert abs(np.median(sole[:30])) < 0.03  # the actor starts standing on the floor
        assert (sole < -0.03).mean() < 0.01  # and never sinks into it
        speed = np.linalg.norm(np.diff(clip.joints, axis=0), axis=-1) * clip.fps
        assert speed.max() < 8.0  # measured 4.0 / 5.9 m/s (a jump's swinging hands)


def test_labels_are_present_and_their_seconds_are_pinned(clips):
    allowed = {"walk", "stand", "squat", "unlabelled"}
    for clip in clips:
        assert clip.labels.shape == (clip.n_frames,) and set(clip.labels) <= allowed
        assert {"walk", "stand"} <= set(clip.labels)
    seconds = seconds_per_label(clips)
    assert sum(seconds.values()) == pytest.approx((688 + 1128) / 30)
    assert seconds == pytest.approx({"unlabelled": 29.9, "walk": 16.1, "stand": 14.5}, abs=0.5)


def test_labelling_rules_on_a_synthetic_track():
    fps = 30.0
    n = 120
    transl = np.zeros((n, 3))
    transl[:, 2] = 0.98
    transl[40:80, 0] = np.arange(40) * 1.0 / fps  # 1 m/s for 40 frames
    transl[80:, 0] = transl[79, 0]
    transl[100:, 2] = 0.5  # pelvis at half height: squat
    soles = np.zeros(n)
    labels = label_frames(transl, soles, fps, standing_pelvis_m=0.98)
    assert labels[10] == "stand" and labels[60] == "walk" and labels[115] == "squat"
    soles[30] = 0.3  # one airborne frame: it and 0.4 s around it are unlabelled
    labels = label_frames(transl, soles, fps, standing_pelvis_m=0.98)
    assert (labels[18:43] == "unlabelled").all() and labels[5] == "stand" and labels[60] == "walk"
    assert list(merge_short_runs(np.array(list("aaaabaaaa")), 3)) == list("aaaaaaaaa")


def test_missing_folder_names_the_debian_package(tmp_path: Path):
    with pytest.raises(MotionFileError, match="assimp-testmodels"):
        load_cmu_clips(tmp_path / "no-such-folder")
    with pytest.raises(MotionFileError, match="assimp-testmodels"):
        load_cmu_clips(tmp_path)  # exists but holds no CMU clip


def test_a_non_cmu_skeleton_is_refused(body):
    with pytest.raises(MotionFileError, match="not a CMU-skeleton BVH"):
        retarget_cmu(parse_bvh(SMALL_BVH, "small.bvh"), body)


def test_axes_map_y_up_to_z_up():
    assert np.allclose(CMU_TO_WORLD @ [0, 1, 0], [0, 0, 1]) and np.allclose(CMU_TO_WORLD @ [0, 0, 1], [0, -1, 0])
    assert np.isclose(np.linalg.det(CMU_TO_WORLD), 1.0)
