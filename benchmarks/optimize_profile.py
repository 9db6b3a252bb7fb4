"""Where one Adam step of the motion optimisation spends its time, on a real completed motion.

    python benchmarks/optimize_profile.py [--scene data/scenes/apartment_0.ply] [--seed 7] [--threads 1]

Populates the scene once without optimisation (`sit,lie,stand`, 1 sample) to get a completed motion, plants
its feet as `optimize_sequence` does, then times (forward + backward, median of 10 after a warm-up) the full
step and its parts on that motion: the step on the frames that need work (the default, `optimize.windows`) and on
every frame, with the body's kinematics compiled (default) and through autograd (issue 19's baseline), the
residual motion, the body's kinematics (one vertex) and skinning (the
optimiser's vertex subset), the SDF lookup, ground lookup and scene terms on the subset and on the active
vertices, and the whole step with all of the subset (`scene_vertices_per_frame=0`) for comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from measure import median_ms  # noqa: E402

import scenemotion.optimize.losses as losses  # noqa: E402
import scenemotion.optimize.motion as motion  # noqa: E402
from scenemotion.config import DEFAULT_POPULATE  # noqa: E402
from scenemotion.geometry.preprocess import preprocess_scene  # noqa: E402
from scenemotion.geometry.sdf_torch import TorchSDF  # noqa: E402
from scenemotion.optimize.footplant import plant_feet  # noqa: E402
from scenemotion.pipeline import load_pipeline_models, populate  # noqa: E402


def timed(fn) -> float:
    """Median milliseconds of `fn()` over 10 calls after one warm-up call."""
    return median_ms(fn, 10, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "data" / "scenes" / "apartment_0.ply"))
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    config = DEFAULT_POPULATE.replace(optimize=False, preview=False, glb=False, bvh=False)
    models = load_pipeline_models(config)
    body, optim = models.body, DEFAULT_POPULATE.optim
    with tempfile.TemporaryDirectory() as tmp:
        res = populate(args.scene, ["sit", "lie", "stand"], 1, args.seed, config, out=tmp,
                       cache_root=str(ROOT / ".cache"), models=models)
    done = res.samples[0].completed
    pre = preprocess_scene(args.scene, config.preprocess, cache_root=str(ROOT / ".cache"))
    sdf = TorchSDF(pre.sdf)
    planted = plant_feet(body, pre.floor, done.pose, done.global_orient, done.transl, done.fps, optim.plant,
                         anchor_frames=done.anchor_frames)
    p0, o0, t0, _ = motion._inputs(body, planted.pose, planted.global_orient, planted.transl)
    frames = p0.shape[1]
    mask = motion.anchor_mask(done.anchor_frames, 1, frames)
    stance = torch.as_tensor(planted.stance)
    rows = []

    def step_of(cfg, windowed: bool = False) -> float:
        objective = motion.MotionObjective(body, sdf, pre.floor, p0, o0, t0, mask, cfg, done.fps, stance)
        objective, residual = motion.work_objective(objective, motion.work_windows(objective) if windowed else None)
        objective.terms(*residual.motion(), refresh=True)

        def step() -> None:
            for x in residual.params:
                x.grad = None
            objective.total(objective.terms(*residual.motion())).sum().backward()
        return timed(step)

    whole = motion.MotionObjective(body, sdf, pre.floor, p0, o0, t0, mask, optim, done.fps, stance)
    windows = motion.work_windows(whole)
    kept = frames if windows is None else len(windows.index)
    rows.append((f"step on the frames that need work ({kept} of {frames}; default)", step_of(optim, True)))
    rows.append(("whole step, every frame, active vertices", step_of(optim)))
    body.compiled_kinematics = False
    rows.append(("... with the kinematics through autograd (before issue 19)", step_of(optim)))
    body.compiled_kinematics = True
    rows.append(("whole step, every vertex of the subset", step_of(dataclasses.replace(optim, scene_vertices_per_frame=0))))
    objective = motion.MotionObjective(body, sdf, pre.floor, p0, o0, t0, mask, optim, done.fps, stance)
    residual = motion.ResidualMotion(p0, o0, t0, mask, optim)

    def residual_motion() -> None:
        p, o, t = residual.motion()
        (p.sum() + o.sum() + t.sum()).backward()
    rows.append(("residual motion (smoothing)", timed(residual_motion)))
    flat = [x.reshape(frames, -1).clone().requires_grad_() for x in (p0, o0, t0)]

    def kinematics() -> None:
        body(*flat, vertex_ids=objective.vertex_ids[:1]).joints.sum().backward()
    rows.append(("body kinematics (joints), compiled", timed(kinematics)))
    body.compiled_kinematics = False
    rows.append(("body kinematics (joints), autograd", timed(kinematics)))
    body.compiled_kinematics = True

    def skinned() -> None:
        out = body(*flat, vertex_ids=objective.vertex_ids)
        (out.vertices.sum() + out.joints.sum()).backward()
    rows.append((f"body kinematics + skinning of {len(objective.vertex_ids)} vertices", timed(skinned)))
    with torch.no_grad():
        verts = body(*flat, vertex_ids=objective.vertex_ids).vertices.reshape(1, frames, -1, 3)
    objective.select_active(verts)
    moving = verts.clone().requires_grad_()
    rows.append((f"jump term ({verts.shape[2]} vertices), compiled",
                 timed(lambda: losses.jump_loss(moving, objective.allowed_move).sum().backward())))
    rows.append(("jump term, autograd",
                 timed(lambda: losses.jump_loss_reference(moving, objective.allowed_move).sum().backward())))
    for label, which in (("subset", None), ("active", objective.active)):
        leaf = verts.clone().requires_grad_()
        tol = objective.tolerance if which is None else objective.tolerance[which]

        def autograd_terms() -> None:
            v = leaf if which is None else torch.gather(leaf, 2, which[..., None].expand(-1, -1, -1, 3))
            d = objective.sdf(v)
            h = v[..., 2] - objective.ground(v[..., :2])
            (optim.w_penetration * losses.penetration_loss(d, h, tol)
             + optim.w_support * losses.support_loss(d, h, optim.support_margin_m)).sum().backward()

        def compiled_terms() -> None:
            pen, sup = objective._scene_terms(leaf, which)
            (optim.w_penetration * pen + optim.w_support * sup).sum().backward()
        name = f"SDF + ground + penetration + support, {label} ({tol.shape[-1]} per frame)"
        rows.append((f"{name}, compiled", timed(compiled_terms)))
        rows.append((f"{name}, autograd", timed(autograd_terms)))
    print(f"one Adam step on a completed motion of {frames} frames ({Path(args.scene).stem}, seed {args.seed}), "
          f"{args.threads} torch thread(s); forward + backward, median of 10")
    print()
    print("| part | ms |")
    print("|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.1f} |")
    print(f"\nper frame of the motion and step (default): {1000 * rows[0][1] / frames:.0f} µs "
          f"(every frame: {1000 * rows[1][1] / frames:.0f} µs); {optim.iterations} steps: "
          f"{rows[0][1] * optim.iterations / 1000:.2f} s")


if __name__ == "__main__":
    main()
