"""`--body smplx` end to end on a fabricated SMPL-X model file: retargeting from Anny, the AMASS-style npz,
`populate` on a shipped room, and the one-line errors of a bad model path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from smplx_model import fabricate_smplx_npz

from scenemotion.body import load_body, pose_code
from scenemotion.body.smplx_retarget import (
    SMPLX_FROM_ANNY,
    amass_arrays,
    retarget_error,
    retarget_to_smplx,
)

smplx = pytest.importorskip("smplx")

ROOM = Path(__file__).resolve().parents[1] / "data" / "scenes" / "bedroom_0.ply"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A folder in the official layout, `smplx/SMPLX_NEUTRAL.npz`, holding the blocky fabricated human."""
    root = tmp_path_factory.mktemp("smplx_model")
    (root / "smplx").mkdir()
    fabricate_smplx_npz(root / "smplx" / "SMPLX_NEUTRAL.npz", human_skeleton=True)
    return root


@pytest.fixture(scope="module")
def bodies(model_dir: Path):
    return load_body("anny"), load_body("smplx", model_path=model_dir)


def anny_motion(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random Anny motion: bones turned up to ~0.5 rad, any orientation, pelvis anywhere."""
    g = torch.Generator().manual_seed(seed)
    local = pose_code.axis_angle_to_rotmat(torch.randn(n, 37, 3, generator=g, dtype=torch.float64) * 0.3)
    root = pose_code.axis_angle_to_rotmat(torch.randn(n, 3, generator=g, dtype=torch.float64))
    return (pose_code.encode(local).float().numpy(), pose_code.rotmat_to_6d(root).float().numpy(),
            torch.randn(n, 3, generator=g).numpy())


def test_retargeted_limbs_point_exactly_along_annys(bodies):
    """Every `limb` row of the map: the SMPL-X bone's posed direction equals the Anny limb's (< 0.01°)."""
    anny, body = bodies
    pose, orient, transl = anny_motion(16, seed=1)
    p, o, t = retarget_to_smplx(anny, body)(pose, orient, transl)
    with torch.no_grad():
        ja = anny(*(torch.as_tensor(x) for x in (pose, orient, transl))).joints.double().numpy()
        jx = body(*(torch.as_tensor(x) for x in (p, o, t))).joints.double().numpy()
    child = {"hip": "knee", "knee": "ankle", "shoulder": "elbow", "elbow": "wrist", "collar": "shoulder"}
    checked = 0
    for name, (kind, *args) in SMPLX_FROM_ANNY.items():
        part = name.split("_")[-1]
        if kind != "limb" or part not in child:
            continue
        side = name.split("_")[0]
        xs, xe = body.joint_names.index(name), body.joint_names.index(f"{side}_{child[part]}")
        a_s, a_e = anny.joint_names.index(args[1]), anny.joint_names.index(args[2])
        dx, da = jx[:, xe] - jx[:, xs], ja[:, a_e] - ja[:, a_s]
        cos = (dx * da).sum(-1) / np.linalg.norm(dx, axis=-1) / np.linalg.norm(da, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1e-2, name
        checked += 1
    assert checked == 10
    # the root turns with Anny's, and the pelvis only rises by the rest-height difference
    np.testing.assert_allclose(pose_code.sixd_to_rotmat(torch.as_tensor(o)).numpy(),
                               pose_code.sixd_to_rotmat(torch.as_tensor(orient)).numpy(), atol=1e-5)
    lift = float(body.rest_transl[2] - anny.rest_transl[2])
    np.testing.assert_allclose(t - transl, np.tile([0.0, 0.0, lift], (16, 1)), atol=1e-5)


def test_retargeting_error_stays_near_what_the_proportions_cost(bodies):
    """Joint error at corresponding joints (pelvis-relative, size-scaled) is within the rest-pose proportion
    cost plus a few centimetres; Anny's rest pose retargeted is a few centimetres off only."""
    anny, body = bodies
    moving = retarget_error(anny, body, *anny_motion(64, seed=2))
    rest = retarget_error(anny, body, *(x.numpy() for x in anny.rest_inputs(1)))
    assert rest["error_m"] < 0.08 and moving["error_m"] < moving["error_rest_m"]
    assert moving["error_max_m"] < 0.3


def test_amass_npz_reproduces_the_vertices_in_smplx(bodies, model_dir: Path):
    """`smplx.SMPLX` from the AMASS-style arrays, z-up, gives our SMPL-X vertices within 1 mm."""
    _, body = bodies
    pose, orient, transl = (x.numpy() for x in body.rest_inputs(5))
    g = torch.Generator().manual_seed(4)
    pose = pose_code.encode(pose_code.axis_angle_to_rotmat(torch.randn(5, 21, 3, generator=g) * 0.4)).numpy()
    orient = pose_code.rotmat_to_6d(pose_code.axis_angle_to_rotmat(torch.randn(5, 3, generator=g))).numpy()
    transl = transl + torch.randn(5, 3, generator=g).numpy()
    with torch.no_grad():
        ours = body(*(torch.as_tensor(x) for x in (pose, orient, transl))).vertices.numpy()
    a = amass_arrays(body, pose, orient, transl, 30.0)
    assert a["trans"].shape == (5, 3) and a["root_orient"].shape == (5, 3) and a["pose_body"].shape == (5, 63)
    assert a["pose_hand"].shape == (5, 90) and str(a["gender"]) == "neutral" and float(a["mocap_framerate"]) == 30
    layer = smplx.SMPLX(str(model_dir / "smplx" / "SMPLX_NEUTRAL.npz"), gender="neutral", use_pca=False,
                        flat_hand_mean=True, num_betas=int(a["num_betas"]), batch_size=5)
    t = {k: torch.as_tensor(np.asarray(a[k]), dtype=torch.float32) for k in ("trans", "root_orient", "pose_body",
                                                                             "pose_hand", "betas")}
    with torch.no_grad():
        theirs = layer(betas=t["betas"][None].expand(5, -1), global_orient=t["root_orient"], body_pose=t["pose_body"],
                       left_hand_pose=t["pose_hand"][:, :45], right_hand_pose=t["pose_hand"][:, 45:],
                       transl=t["trans"]).vertices.numpy()
    assert np.abs(theirs - ours).max() < 1e-3


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenemotion.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_populate_with_smplx_writes_smplx_outputs(model_dir: Path, tmp_path: Path):
    """`populate --body smplx` on the shipped bedroom: motion.npz in SMPL-X (126 code, 55 joints,
    `smplx/neutral`), motion_amass.npz reproducing its joints through `smplx`, no Anny-only writers."""
    out = tmp_path / "out"
    r = _cli("populate", str(ROOM), "--actions", "sit,stand", "--no-optimize", "--no-preview", "--out", str(out),
             "--cache", str(tmp_path / "cache"), "--body", "smplx", "--body-model-path", str(model_dir))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "motion.bvh are written for Anny's skeleton only" in r.stderr
    sample = out / "bedroom_0" / "sit-stand_seed0" / "sample_0"
    assert sorted(p.name for p in sample.iterdir()) == ["motion.npz", "motion_amass.npz"]
    m, a = np.load(sample / "motion.npz"), np.load(sample / "motion_amass.npz")
    n = len(m["transl"])
    assert str(m["body_model"]) == "smplx/neutral" and m["pose"].shape == (n, 126) and m["joints"].shape == (n, 55, 3)
    assert list(m["actions"]) == ["sit", "stand"] and a["pose_body"].shape == (n, 63)
    layer = smplx.SMPLX(str(model_dir / "smplx" / "SMPLX_NEUTRAL.npz"), use_pca=False, flat_hand_mean=True,
                        batch_size=n)
    t = {k: torch.as_tensor(a[k], dtype=torch.float32) for k in ("trans", "root_orient", "pose_body", "pose_hand")}
    with torch.no_grad():
        joints = layer(global_orient=t["root_orient"], body_pose=t["pose_body"], left_hand_pose=t["pose_hand"][:, :45],
                       right_hand_pose=t["pose_hand"][:, 45:], transl=t["trans"]).joints[:, :55].numpy()
    assert np.abs(joints - m["joints"]).max() < 1e-3


@pytest.mark.parametrize("command", ["populate", pytest.param("anchors", marks=pytest.mark.slow),
                                     pytest.param("collection", marks=pytest.mark.slow)])
def test_a_missing_smplx_model_is_one_line_and_exit_2(command: str, tmp_path: Path):
    """Before anything runs: the path named, the expected file named, no traceback, exit code 2."""
    missing = tmp_path / "no_such_models"
    r = _cli(command, str(ROOM), "--out", str(tmp_path / "out"), "--body", "smplx", "--body-model-path",
             str(missing), timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [line for line in r.stderr.splitlines() if line.strip() and "WARNING" not in line]
    assert len(lines) == 1 and str(missing) in lines[0] and "SMPLX_NEUTRAL.npz" in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_an_unreadable_smplx_model_is_one_line_and_exit_2(tmp_path: Path):
    """A file that is not an SMPL-X model: one line naming it, exit 2."""
    bad = tmp_path / "SMPLX_NEUTRAL.npz"
    bad.write_bytes(b"not a model")
    r = _cli("populate", str(ROOM), "--out", str(tmp_path / "out"), "--body", "smplx", "--body-model-path", str(bad),
             timeout=60)
    assert r.returncode == 2 and len([x for x in r.stderr.splitlines() if x.strip()]) == 1, r.stderr
    assert str(bad) in r.stderr and "SMPL-X" in r.stderr
