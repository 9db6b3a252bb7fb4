"""Body models: conventions (z up, faces −Y, pelvis root), pose code, equivariance, gradients, parts, SMPL-X."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from smplx_model import fabricate_smplx_npz

from scenemotion.body import load_body, pose_code
from scenemotion.body.anny_body import AnnyBody, data_path, read_arrays
from scenemotion.body.build import check_error
from scenemotion.errors import BodyInputError, BodyModelError, UnknownBodyModelError

torch.set_num_threads(2)

TOPOLOGY_SIZES = {"lowres": (1229, 2454), "full": (13718, 27420)}


@pytest.fixture(scope="module", params=["lowres", "full"])
def anny(request) -> AnnyBody:
    return load_body("anny", request.param)


def random_inputs(body, batch: int, seed: int, max_angle: float = 1.0):
    """A random pose code (bone angles up to `max_angle` rad), orientation and root position."""
    g = torch.Generator().manual_seed(seed)
    n = len(body.bone_names)
    axis = torch.nn.functional.normalize(torch.randn(batch, n, 3, generator=g), dim=-1)
    local = pose_code.axis_angle_to_rotmat(axis * max_angle * torch.rand(batch, n, 1, generator=g))
    orient = pose_code.rotmat_to_6d(pose_code.random_rotmat((batch,), generator=g))
    transl = torch.randn(batch, 3, generator=g)
    return pose_code.encode(local), orient, transl


# ---- conventions ------------------------------------------------------------------------------

def test_anny_sizes_and_pose_dim(anny):
    n_vert, n_face = TOPOLOGY_SIZES[anny.topology]
    assert anny.num_vertices == n_vert and anny.faces.shape == (n_face, 3)
    assert anny.num_joints == 38 and anny.rest_joints.shape == (38, 3) and anny.rest_vertices.shape == (n_vert, 3)
    assert anny.pose_dim == 6 * 37 == 222
    assert anny.bone_names == anny.joint_names[1:] and anny.joint_names[0] == "root" and anny.parents[0] == -1
    assert int(anny.faces.max()) == n_vert - 1 and int(anny.faces.min()) == 0


def test_rest_pose_stands_on_the_floor_upright_facing_minus_y(anny):
    pose, orient, transl = anny.rest_inputs(2)
    out = anny(pose, orient, transl)
    assert out.vertices.shape == (2, anny.num_vertices, 3) and out.joints.shape == (2, 38, 3)
    assert torch.allclose(out.vertices, anny.rest_vertices.expand(2, -1, -1), atol=1e-6)
    assert torch.allclose(out.joints[:, 0], transl)  # transl is the pelvis position
    v, j = out.vertices[0], dict(zip(anny.joint_names, out.joints[0]))
    assert abs(float(v[:, 2].min())) < 1e-4  # soles on z = 0
    assert 1.6 < float(v[:, 2].max()) < 1.9
    assert float(j["root"][0]) == 0.0 and float(j["root"][1]) == 0.0 and 0.8 < float(j["root"][2]) < 1.1
    assert j["head"][2] > j["neck01"][2] > j["root"][2] > j["lowerleg01.L"][2] > j["foot.L"][2]  # +z is up
    assert j["eye.L"][1] < j["head"][1] - 0.05  # the face is on the −Y side
    toes_heels = v[anny.parts["soles"], 1]
    assert toes_heels.min() < -0.15 and toes_heels.max() < 0.1  # feet point to −Y
    assert j["wrist.L"][0] > 0.3 and j["wrist.R"][0] < -0.3  # left side at +x (right-handed frame)


def test_matches_annys_own_output_stored_with_the_data(anny):
    arrays = read_arrays(data_path(anny.topology))
    assert check_error(anny, arrays) < 1e-5


def test_knee_flexion_is_a_positive_rotation_about_x(anny):
    rot = torch.eye(3).repeat(1, len(anny.bone_names), 1, 1)
    rot[0, anny.bone_names.index("lowerleg01.L")] = pose_code.axis_angle_to_rotmat(torch.tensor([math.pi / 2, 0, 0]))
    _, orient, transl = anny.rest_inputs(1)
    out = anny(pose_code.encode(rot), orient, transl)
    foot, knee = out.joints[0, anny.joint_names.index("foot.L")], out.joints[0, anny.joint_names.index("lowerleg01.L")]
    assert foot[1] - knee[1] > 0.3 and abs(float(foot[2] - knee[2])) < 0.1  # the shin swings back (+Y)


# ---- equivariance, gradients, determinism -----------------------------------------------------------

def test_yaw_rotates_the_body_about_the_pelvis_and_transl_moves_it(anny):
    pose, orient, transl = random_inputs(anny, 3, seed=1)
    yaw = pose_code.yaw_rotmat(torch.tensor([0.3, -2.0, math.pi]))
    base = anny(pose, orient, transl)
    turned = anny(pose, pose_code.rotmat_to_6d(yaw @ pose_code.sixd_to_rotmat(orient)), transl)
    expected = (base.vertices - transl[:, None]) @ yaw.transpose(1, 2) + transl[:, None]
    assert torch.allclose(turned.vertices, expected, atol=1e-5)
    assert torch.allclose(turned.joints[:, 0], transl, atol=1e-6)
    shift = torch.tensor([1.5, -2.0, 0.25])
    moved = anny(pose, orient, transl + shift)
    assert torch.allclose(moved.vertices, base.vertices + shift, atol=1e-5)


def test_gradients_flow_to_pose_orientation_and_translation(anny):
    pose, orient, transl = (t.clone().requires_grad_(True) for t in random_inputs(anny, 2, seed=2))
    out = anny(pose, orient, transl)
    (out.vertices[..., 2] ** 2).sum().add((out.joints ** 2).sum()).backward()
    for t in (pose, orient, transl):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    assert (pose.grad.reshape(2, -1, 6).abs().sum(-1) > 0).float().mean() > 0.9  # nearly every bone moves something


def test_same_inputs_give_bit_identical_outputs():
    a, b = load_body("anny", "lowres"), load_body("anny", "lowres")
    inputs = random_inputs(a, 8, seed=3)
    first, second, other = a(*inputs), a(*inputs), b(*inputs)
    assert torch.equal(first.vertices, second.vertices) and torch.equal(first.vertices, other.vertices)
    assert torch.equal(first.joints, other.joints)


def test_bad_input_shapes_raise_a_body_input_error():
    body = load_body("anny", "lowres")
    pose, orient, transl = body.rest_inputs(2)
    with pytest.raises(BodyInputError, match="222"):
        body(pose[:, :-6], orient, transl)
    with pytest.raises(BodyInputError, match="global_orient"):
        body(pose, orient[:1], transl)
    with pytest.raises(BodyInputError, match="transl"):
        body(pose, orient, transl[:, :2])


# ---- pose code ---------------------------------------------------------------------------------

def test_encode_decode_round_trip_and_identity_code():
    rot = pose_code.random_rotmat((64, 37), seed=4)
    code = pose_code.encode(rot)
    assert code.shape == (64, 222)
    assert (pose_code.decode(code) - rot).abs().max() < 1e-5
    ident = pose_code.decode(pose_code.identity_code(3, 37))
    assert torch.equal(ident, torch.eye(3).expand(3, 37, 3, 3))
    assert pose_code.IDENTITY_6D == tuple(pose_code.rotmat_to_6d(torch.eye(3)).tolist())


def test_gram_schmidt_gives_rotations_from_any_6d_vector():
    g = torch.Generator().manual_seed(5)
    rot = pose_code.sixd_to_rotmat(torch.randn(100, 6, generator=g) * 3)
    assert torch.allclose(rot.transpose(-1, -2) @ rot, torch.eye(3).expand(100, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(100), atol=1e-5)


def test_yaw_and_axis_angle_helpers():
    yaw = torch.linspace(-3.1, 3.1, 13)
    assert torch.allclose(pose_code.rotmat_to_yaw(pose_code.yaw_rotmat(yaw)), yaw, atol=1e-6)
    assert torch.allclose(pose_code.facing_direction(torch.eye(3)), torch.tensor([0.0, -1.0, 0.0]))
    assert torch.allclose(pose_code.facing_direction(pose_code.yaw_rotmat(torch.tensor(math.pi / 2))),
                          torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)  # a quarter turn left faces +x
    rot = pose_code.random_rotmat((200,), seed=6, dtype=torch.float64)
    assert (pose_code.axis_angle_to_rotmat(pose_code.rotmat_to_axis_angle(rot)) - rot).abs().max() < 1e-9
    near_pi = torch.tensor([[math.pi - 1e-7, 0, 0], [0, 0, 1e-9]], dtype=torch.float64)
    back = pose_code.rotmat_to_axis_angle(pose_code.axis_angle_to_rotmat(near_pi))
    assert torch.allclose(pose_code.axis_angle_to_rotmat(back), pose_code.axis_angle_to_rotmat(near_pi), atol=1e-9)
    assert torch.equal(pose_code.random_rotmat((4,), seed=7), pose_code.random_rotmat((4,), seed=7))


# ---- contact parts -----------------------------------------------------------------------------

def test_contact_parts_have_plausible_sizes_and_places(anny):
    parts, v, n = anny.parts, anny.rest_vertices, anny.num_vertices
    j = dict(zip(anny.joint_names, anny.rest_joints))
    pelvis = j["root"]
    for name, idx in parts.items():
        assert 0 < len(idx) < 0.25 * n, name
        assert len(torch.unique(idx)) == len(idx) and int(idx.max()) < n
    assert len(parts["soles"]) == len(parts["left_foot"]) + len(parts["right_foot"])
    soles = v[parts["soles"]]
    assert float(soles[:, 2].min()) < 1e-3 and float(soles[:, 2].max()) < 0.03
    assert (v[parts["left_foot"], 0] > 0.05).all() and (v[parts["right_foot"], 0] < -0.05).all()
    seat = v[parts["buttocks"]]
    assert (seat[:, 1] > pelvis[1]).all()  # behind the pelvis (+Y)
    assert pelvis[2] - 0.25 < seat[:, 2].mean() < pelvis[2] and seat[:, 2].max() > pelvis[2] - 0.05
    back = v[parts["back"]]
    torso = v[(v[:, 2] > back[:, 2].min()) & (v[:, 2] < back[:, 2].max()) & (v[:, 0].abs() < 0.15)]
    assert back[:, 1].mean() > torso[:, 1].mean() + 0.03  # behind the torso
    assert pelvis[2] < back[:, 2].mean() < j["neck01"][2]
    hands = v[parts["hands"]]
    for side, sign in (("L", 1), ("R", -1)):
        mine = hands[hands[:, 0] * sign > 0]
        shoulder, wrist = j[f"upperarm01.{side}"], j[f"wrist.{side}"]
        assert len(mine) > 0
        assert (mine - shoulder).norm(dim=-1).mean() > (wrist - shoulder).norm()  # past the wrist: end of the arm


# ---- factory and data files ---------------------------------------------------------------------

def test_unknown_body_name_lists_the_known_ones():
    with pytest.raises(UnknownBodyModelError, match="anny.*smplx"):
        load_body("smpl")
    with pytest.raises(UnknownBodyModelError, match="lowres, full"):
        load_body("anny", topology="medium")


def test_missing_or_corrupt_data_file_says_how_to_rebuild(tmp_path: Path):
    with pytest.raises(BodyModelError, match="scenemotion.body.build"):
        load_body("anny", data_directory=tmp_path)
    (tmp_path / "anny_lowres.npz").write_bytes(data_path("lowres").read_bytes()[:5000])
    with pytest.raises(BodyModelError, match="unreadable"):
        load_body("anny", data_directory=tmp_path)


def test_shipped_data_is_small():
    assert sum(data_path(t).stat().st_size for t in TOPOLOGY_SIZES) < 3 * 2**20


@pytest.mark.slow
def test_a_non_default_phenotype_is_built_with_anny_and_cached(tmp_path: Path, monkeypatch):
    pytest.importorskip("anny", reason="building a non-default body needs the optional `anny` extra "
                                       "(pip install -e '.[anny]')")
    repo_cache = Path(__file__).resolve().parents[1] / ".cache" / "anny"
    if repo_cache.exists():
        monkeypatch.setenv("ANNY_CACHE_DIR", str(repo_cache))
    tall = load_body("anny", "lowres", phenotype={"height": 1.0}, cache_root=tmp_path)
    assert tall.rest_height_m > load_body("anny", "lowres").rest_height_m + 0.05
    assert len(list((tmp_path / "body").glob("anny_lowres_*.npz"))) == 1


# ---- SMPL-X adapter ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def smplx_file(tmp_path_factory) -> Path:
    pytest.importorskip("smplx")
    return fabricate_smplx_npz(tmp_path_factory.mktemp("smplx") / "SMPLX_NEUTRAL.npz")


def test_smplx_adapter_implements_the_interface(smplx_file: Path):
    body = load_body("smplx", model_path=smplx_file.parent)  # a folder holding SMPLX_NEUTRAL.npz
    assert body.name == "smplx" and body.pose_dim == 126 and body.num_vertices == 10475 and body.num_joints == 55
    assert body.bone_names[0] == "left_hip" and body.bone_names[-1] == "right_wrist"
    pose, orient, transl = body.rest_inputs(2)
    rest = body(pose, orient, transl)
    assert torch.allclose(rest.vertices[0], body.rest_vertices, atol=1e-5)
    assert abs(float(body.rest_vertices[:, 2].min())) < 1e-5 and torch.allclose(rest.joints[:, 0], transl)

    pose, orient, transl = (t.requires_grad_(True) for t in random_inputs(body, 2, seed=8))
    out = body(pose, orient, transl)
    assert out.vertices.shape == (2, 10475, 3) and out.joints.shape == (2, 55, 3)
    assert torch.allclose(out.joints[:, 0], transl, atol=1e-6)
    out.vertices.sum().backward()
    assert all(t.grad is not None and t.grad.abs().sum() > 0 for t in (pose, orient, transl))

    yaw = pose_code.yaw_rotmat(torch.tensor([0.7, -1.2]))
    with torch.no_grad():
        turned = body(pose, pose_code.rotmat_to_6d(yaw @ pose_code.sixd_to_rotmat(orient)), transl)
        again = body(pose, orient, transl)
    expected = (out.vertices.detach() - transl.detach()[:, None]) @ yaw.transpose(1, 2) + transl.detach()[:, None]
    assert torch.allclose(turned.vertices, expected, atol=1e-5)
    assert torch.equal(again.vertices, out.vertices.detach())


def test_smplx_adapter_matches_smplx_itself_in_its_own_frame(smplx_file: Path):
    import smplx

    body = load_body("smplx", model_path=smplx_file)
    g = torch.Generator().manual_seed(9)
    global_orient, body_pose, transl = torch.randn(2, 3, generator=g), 0.4 * torch.randn(2, 63, generator=g), \
        torch.randn(2, 3, generator=g)
    layer = smplx.SMPLX(str(smplx_file), use_pca=False, num_betas=10, batch_size=2)  # axis-angle API; adds mean hands
    with torch.no_grad():
        ref = layer(global_orient=global_orient, body_pose=body_pose, transl=transl)
        ours = body(*body.from_smplx_params(global_orient, body_pose, transl))
    c = torch.tensor([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # SMPL-X's y-up, +z-facing frame -> ours
    assert (ours.vertices - ref.vertices @ c.T).abs().max() < 1e-4
    assert (ours.joints - ref.joints[:, :55] @ c.T).abs().max() < 1e-4
    back = body.to_smplx_params(*body.from_smplx_params(global_orient, body_pose, transl))
    assert torch.allclose(pose_code.axis_angle_to_rotmat(back[0]), pose_code.axis_angle_to_rotmat(global_orient),
                          atol=1e-5)
    assert torch.allclose(back[2], transl, atol=1e-5)


def test_smplx_without_model_files_says_where_to_get_them(tmp_path: Path):
    pytest.importorskip("smplx")
    with pytest.raises(BodyModelError, match="SMPLX_NEUTRAL"):
        load_body("smplx", model_path=tmp_path)


def test_body_from_config_uses_the_shipped_default():
    from scenemotion.body import body_from_config
    from scenemotion.config import DEFAULT_BODY

    body = body_from_config(DEFAULT_BODY)
    assert body.topology == "lowres" and body.phenotype == DEFAULT_BODY.phenotype()
    assert body_from_config(DEFAULT_BODY, export=True).topology == "full"


def test_a_fresh_process_loads_the_shipped_body_without_anny():
    code = ("import sys; from scenemotion.body import load_body; "
            "b = load_body('anny', 'full'); print(b.num_vertices, len(b.parts['soles'])); "
            "assert 'anny' not in sys.modules")  # its load time: benchmarks/body.py
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr
    vertices, soles = map(int, done.stdout.split())
    assert vertices > 10_000 and soles > 0


# ---- the compiled kinematics (body.kinematics) ------------------------------------------------

def _posed_with_grads(body, inputs, compiled: bool, vertex_ids=None):
    """Vertices, joints and the gradients of a fixed random projection of both, on one kinematics path."""
    body.compiled_kinematics = compiled
    try:
        x = [t.clone().requires_grad_() for t in inputs]
        out = body(*x, vertex_ids=vertex_ids)
        g = torch.Generator().manual_seed(5)
        w_v = torch.randn(out.vertices.shape, generator=g, dtype=out.vertices.dtype)
        w_j = torch.randn(out.joints.shape, generator=g, dtype=out.joints.dtype)
        ((out.vertices * w_v).sum() + (out.joints * w_j).sum()).backward()
        return out.vertices.detach(), out.joints.detach(), [t.grad for t in x]
    finally:
        body.compiled_kinematics = True


def test_compiled_kinematics_give_the_torch_paths_vertices_joints_and_gradients(anny):
    """The fused numba pass (Gram–Schmidt, tree, skinning transforms; hand-written backward) against autograd
    through the plain torch levels, on unnormalised random codes far from the rest pose."""
    pose, orient, transl = random_inputs(anny, 6, seed=3, max_angle=2.5)
    g = torch.Generator().manual_seed(4)
    pose = pose * (0.5 + torch.rand(pose.shape, generator=g))  # not orthonormal: Gram–Schmidt has work to do
    ids = torch.arange(0, anny.num_vertices, 7)
    fast = _posed_with_grads(anny, (pose, orient, transl), True, ids)
    slow = _posed_with_grads(anny, (pose, orient, transl), False, ids)
    assert torch.allclose(fast[0], slow[0], atol=2e-5) and torch.allclose(fast[1], slow[1], atol=2e-5)
    for a, b in zip(fast[2], slow[2]):
        assert float((a - b).abs().max()) <= 2e-4 * float(b.abs().max())


def test_compiled_kinematics_backward_is_the_exact_gradient():
    """Finite differences in float64 (torch.autograd.gradcheck) through both fused functions; a code whose first
    column is shorter than the Gram–Schmidt's clamp (no finite difference there) gets autograd's gradient."""
    from scenemotion.body import kinematics

    body = load_body("anny", "lowres").double()
    g = torch.Generator().manual_seed(9)
    pose = torch.randn(3, body.pose_dim, generator=g, dtype=torch.float64)
    orient = torch.randn(3, 6, generator=g, dtype=torch.float64)
    transl = torch.randn(3, 3, generator=g, dtype=torch.float64)
    args = tuple(t.clone().requires_grad_() for t in (pose, orient, transl))
    assert torch.autograd.gradcheck(lambda p, o, t: kinematics.pose_transforms(body._tree, p, o, t), args)
    local = pose_code.decode(pose).requires_grad_()
    root = pose_code.sixd_to_rotmat(orient).requires_grad_()
    assert torch.autograd.gradcheck(lambda l, r, t: kinematics.tree_transforms(body._tree, l, r, t),
                                    (local, root, transl.clone().requires_grad_()))
    pose[1, :3] = 1e-9  # bone 0 of frame 1: |a1| below the clamp
    orient[2, 3:] = orient[2, :3] * 2.0  # the root of frame 2: its second column parallel to the first
    fast = _posed_with_grads(body, (pose, orient, transl), True)
    slow = _posed_with_grads(body, (pose, orient, transl), False)
    for a, b in zip(fast[2], slow[2]):
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-9 * float(b.abs().max()))
