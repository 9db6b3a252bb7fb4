"""Build the compact Anny body data once, with the `anny` package: `python -m scenemotion.body.build`.

Anny's first model build reads the MakeHuman assets and writes about 800 MB of safetensors into its
cache (`ANNY_CACHE_DIR`, here `<repo>/.cache/anny` unless set) in about three minutes. From that we
keep only what posing needs, evaluated at one phenotype: rest mesh, joints, skinning weights, faces
(`data/body/anny_<topology>.npz`, tens of kB to 1 MB). Each file also carries Anny's own output for a
few random poses; the build checks our kinematics against it and the tests check it again.
Only Anny's own topologies are used: never `smplx`/`smpl`, whose data Anny downloads under a
non-commercial licence.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np
import torch

import scenemotion.body.pose_code as pose_code
from scenemotion.body.anny_body import DATA_FORMAT, RIG, TOPOLOGIES, AnnyBody, data_dir, read_arrays
from scenemotion.digest import sha256_json
from scenemotion.errors import BodyModelError, ConfigError, UnknownBodyModelError
from scenemotion.io.atomic import atomic_path

PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")
CHECK_SAMPLES = 3  #: random poses whose Anny output is stored with the data
CHECK_MAX_VERTICES = 1500  #: the check output keeps at most this many vertices (evenly spaced)
CHECK_TOLERANCE_M = 1e-5  #: our float32 kinematics must match Anny (float64) to this, in metres


def repo_anny_cache() -> Path:
    """`$ANNY_CACHE_DIR`, else `<repo>/.cache/anny` (ignored by git; never shipped)."""
    env = os.environ.get("ANNY_CACHE_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".cache" / "anny"


def _check_phenotype(phenotype: Mapping[str, float]) -> dict[str, float]:
    unknown = set(phenotype) - set(PHENOTYPE_KEYS)
    if unknown:
        raise ConfigError(f"unknown Anny phenotype parameters {sorted(unknown)}; use {', '.join(PHENOTYPE_KEYS)}")
    out = {k: float(phenotype[k]) for k in PHENOTYPE_KEYS if k in phenotype}
    bad = {k: v for k, v in out.items() if not 0.0 <= v <= 1.0}
    if bad:
        raise ConfigError(f"Anny phenotype values must lie in [0, 1], got {bad}")
    return out


def build_arrays(topology: str, phenotype: Mapping[str, float], anny_cache_dir: str | Path | None = None,
                 seed: int = 0) -> dict[str, np.ndarray]:
    """Rest mesh, joints, skinning and a check sample of Anny at `phenotype`, as arrays for `AnnyBody`."""
    if topology not in TOPOLOGIES:
        raise UnknownBodyModelError("topology", topology, tuple(TOPOLOGIES))
    phenotype = _check_phenotype(phenotype)
    try:
        import anny
        from anny.paths import set_anny_cache_path
    except ImportError as exc:
        raise BodyModelError("building body data needs the `anny` package: pip install anny==0.6.2") from exc
    cache = Path(anny_cache_dir) if anny_cache_dir else repo_anny_cache()
    set_anny_cache_path(cache)
    spec = TOPOLOGIES[topology]
    model = anny.Anny(rig=RIG, topology=spec, skinning_method="lbs", pose_parameterization="local-ref")
    with torch.no_grad():
        out = model(None, phenotype_kwargs=phenotype)  # identity deltas: Anny's zero pose, root at the origin
    bind_v = out["rest_vertices"][0].double()
    bind_h = out["rest_bone_heads"][0].double()
    bind_r = out["rest_bone_poses"][0, :, :3, :3].double()
    ref_r = model.reference_bone_orientations.double()
    eye = torch.eye(3, dtype=torch.float64)
    if not (torch.allclose(bind_r[0], eye, atol=1e-9) and torch.allclose(ref_r[0], eye, atol=1e-9)):
        raise BodyModelError(f"Anny {spec}: the root bone is not world-aligned; this anny version is not supported")
    bind_rotations = ref_r @ bind_r.transpose(-1, -2)  # bind pose -> zero pose, per bone
    bind_rotations[0] = eye
    zero_v = out["vertices"][0].double()
    zero_j = out["bone_poses"][0, :, :3, 3].double()
    # our frame: in the zero pose the soles touch z = 0 and the pelvis (root) is above the origin
    lift = torch.tensor([0.0, 0.0, float(-zero_v[:, 2].min())], dtype=torch.float64)
    rest_j = zero_j + lift
    bind_shift = rest_j[0] - bind_h[0]
    bind_v, bind_h = bind_v + bind_shift, bind_h + bind_shift
    parents = [int(p) for p in model.bone_parents]
    parents[0] = -1
    weights = model.vertex_bone_weights.double()
    indices = model.vertex_bone_indices.long()
    indices = torch.where(weights > 0, indices, torch.zeros_like(indices))  # unused slots point at the root

    n_joint = len(model.bone_labels)
    g = torch.Generator().manual_seed(seed)
    axis = torch.randn(CHECK_SAMPLES, n_joint, 3, generator=g, dtype=torch.float64)
    angle = torch.rand(CHECK_SAMPLES, n_joint, 1, generator=g, dtype=torch.float64)
    rot = pose_code.axis_angle_to_rotmat(axis / axis.norm(dim=-1, keepdim=True) * angle)
    root_transl = torch.randn(CHECK_SAMPLES, 3, generator=g, dtype=torch.float64)
    delta = torch.eye(4, dtype=torch.float64).repeat(CHECK_SAMPLES, n_joint, 1, 1)
    delta[:, :, :3, :3] = rot
    delta[:, 0, :3, 3] = root_transl
    with torch.no_grad():
        posed = model(delta, phenotype_kwargs=phenotype)
    stride = max(1, -(-bind_v.shape[0] // CHECK_MAX_VERTICES))
    check_index = np.arange(0, bind_v.shape[0], stride, dtype=np.int32)

    meta = {
        "format": DATA_FORMAT, "body": "anny", "anny_version": anny.__version__, "rig": RIG, "topology": topology,
        "anny_topology": spec, "phenotype": phenotype, "pose_parameterization": "local-ref",
        "frame": "z up, metres, faces -Y; rest = Anny's zero pose, soles on z=0, root (pelvis) above the origin",
        "licence": "derived from Anny (Apache-2.0 code) and MakeHuman/MPFB2 assets (CC0)",
    }
    arrays = {
        "rest_joints": rest_j.float().numpy(),
        "bind_vertices": bind_v.float().numpy(),
        "bind_joints": bind_h.float().numpy(),
        "bind_rotations": bind_rotations.float().numpy(),
        "parents": np.asarray(parents, dtype=np.int16),
        "joint_names": np.asarray(model.bone_labels, dtype=str),
        "faces": model.faces.numpy().astype(np.int32),
        "skin_indices": indices.numpy().astype(np.uint8),
        "skin_weights": weights.float().numpy(),
        "check_pose": pose_code.encode(rot[:, 1:]).float().numpy(),
        "check_orient": pose_code.rotmat_to_6d(rot[:, 0]).float().numpy(),
        "check_transl": root_transl.float().numpy(),
        "check_vertex_index": check_index,
        "check_vertices": posed["vertices"][:, check_index].float().numpy(),
        "check_joints": posed["bone_poses"][:, :, :3, 3].float().numpy(),
    }
    error = check_error(AnnyBody({**arrays, "meta": np.asarray(json.dumps(meta))}, topology), arrays)
    if not error < CHECK_TOLERANCE_M:
        raise BodyModelError(f"Anny {topology}: our kinematics differ from Anny's by {error:.2e} m; "
                             "the anny version may have changed its pose parameterization")
    meta["check_max_error_m"] = float(f"{error:.3g}")
    arrays["meta"] = np.asarray(json.dumps(meta, sort_keys=True))
    return arrays


def check_error(body: AnnyBody, arrays: Mapping[str, np.ndarray]) -> float:
    """Largest distance (m) between `body` and Anny's stored output for the check poses (vertices and joints)."""
    with torch.no_grad():
        out = body(torch.as_tensor(arrays["check_pose"]), torch.as_tensor(arrays["check_orient"]),
                   torch.as_tensor(arrays["check_transl"]))
    idx = torch.as_tensor(arrays["check_vertex_index"].astype(np.int64))
    dv = (out.vertices[:, idx].double() - torch.as_tensor(arrays["check_vertices"]).double()).norm(dim=-1).max()
    dj = (out.joints.double() - torch.as_tensor(arrays["check_joints"]).double()).norm(dim=-1).max()
    return float(max(dv, dj))


def write_npz(target: str | Path, arrays: Mapping[str, np.ndarray]) -> int:
    """Write a deflated `.npz` atomically with fixed zip timestamps (equal arrays, equal bytes); returns its size."""
    with atomic_path(target) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, buf.getvalue())
    return Path(target).stat().st_size


def default_cache_root() -> Path:
    """`$SCENEMOTION_CACHE`, else `~/.cache/scenemotion` (as the CLI)."""
    return Path(os.environ.get("SCENEMOTION_CACHE", str(Path.home() / ".cache" / "scenemotion")))


def phenotype_arrays(topology: str, phenotype: Mapping[str, float],
                     cache_root: str | Path | None = None) -> dict[str, np.ndarray]:
    """Body data of a non-default phenotype: from `<cache>/body/`, else built with `anny` (minutes at first) and cached."""
    phenotype = _check_phenotype(phenotype)
    root = Path(cache_root) if cache_root else default_cache_root()
    key = sha256_json({"format": DATA_FORMAT, "rig": RIG, "topology": TOPOLOGIES.get(topology, topology),
                       "phenotype": phenotype})[:16]
    path = root / "body" / f"anny_{topology}_{key}.npz"
    if path.exists():
        try:
            return read_arrays(path)
        except BodyModelError:
            pass  # a corrupt cache entry is rebuilt
    anny_cache = os.environ.get("ANNY_CACHE_DIR") or root / "anny"
    arrays = build_arrays(topology, phenotype, anny_cache)
    write_npz(path, arrays)
    return arrays


def main(argv: list[str] | None = None) -> int:
    """Build `data/body/anny_{lowres,full}.npz` at the default phenotype of `BodyConfig`."""
    from scenemotion.config import DEFAULT_BODY

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=data_dir(), help="output folder (default data/body)")
    parser.add_argument("--anny-cache", type=Path, default=repo_anny_cache(), help="Anny's build cache")
    parser.add_argument("--topology", choices=tuple(TOPOLOGIES), action="append", help="default: all")
    args = parser.parse_args(argv)
    torch.set_num_threads(min(2, torch.get_num_threads()))
    for topology in args.topology or TOPOLOGIES:
        t0 = time.perf_counter()
        arrays = build_arrays(topology, DEFAULT_BODY.phenotype(), args.anny_cache)
        size = write_npz(args.out / f"anny_{topology}.npz", arrays)
        meta = json.loads(str(arrays["meta"]))
        print(f"{topology:7s} {arrays['bind_vertices'].shape[0]:6d} vertices {arrays['faces'].shape[0]:6d} faces "
              f"{arrays['rest_joints'].shape[0]:3d} joints  {size / 1024:7.1f} KiB  check error "
              f"{meta['check_max_error_m']:.2e} m  {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
