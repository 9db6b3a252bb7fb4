"""Motion metrics (paper §4, Table 3): APD (diversity), Fréchet distance between Gaussian fits of per-frame
parameters (quality), foot skating and frame jumps (sanity). Used to evaluate stages 3-4
(`completion`, `optimize`) and in the per-sample report.

Per-frame parameters follow the paper's P_i = (θ_i, t_i, φ_i): `motion_features` concatenates our pose
code θ (T, D), pelvis translation t (T, 3, metres) and 6D global orientation φ (T, 6), unscaled.
"""

from __future__ import annotations

import warnings
from typing import Any, Sequence

import numpy as np

from scenemotion.metrics.diversity import MetricInputError


def _finite(a: Any, name: str, ndim: int) -> np.ndarray:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim != ndim or x.size == 0:
        raise MetricInputError(f"{name} must be a non-empty {ndim}-d array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise MetricInputError(f"{name} holds NaN or inf; fix the motion first")
    return x


def motion_features(pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """Per-frame parameters `(T, D + 3 + 6)`: pose code `(T, D)`, translation `(T, 3)` m, 6D orientation `(T, 6)`."""
    p = _finite(pose, "pose", 2)
    o = _finite(global_orient, "global_orient", 2)
    t = _finite(transl, "transl", 2)
    if not (len(p) == len(o) == len(t)) or o.shape[1] != 6 or t.shape[1] != 3:
        raise MetricInputError(f"pose (T, D), global_orient (T, 6), transl (T, 3) must share T; got "
                               f"{p.shape}, {o.shape}, {t.shape}")
    return np.concatenate([p, t, o], axis=1)


def apd(samples: np.ndarray) -> float:
    """Average pairwise distance of `samples (S, T, F)`: S ≥ 2 motions for the same condition (anchors).

    Each sample is flattened to one vector of T·F values; APD is the mean over the S(S−1)/2 unordered
    pairs (equal to the mean over ordered pairs i ≠ j) of the Euclidean distance between those vectors,
    with no division by T or F — the DLow/SAMP convention. Which parameters enter is the caller's choice;
    the paper uses the per-frame body parameters, `motion_features` here. Units are those of the features.
    """
    x = _finite(samples, "APD samples", 3)
    if len(x) < 2:
        raise MetricInputError(f"APD needs at least 2 samples of the same condition, got {len(x)}")
    flat = x.reshape(len(x), -1)
    i, j = np.triu_indices(len(x), k=1)
    return float(np.linalg.norm(flat[i] - flat[j], axis=1).mean())


def gaussian_fit(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean `(F,)` and covariance `(F, F)` (unbiased, N − 1) of `features (N, F)`, N ≥ 2."""
    x = _finite(features, "FD features", 2)
    if len(x) < 2:
        raise MetricInputError(f"a Gaussian fit needs at least 2 rows, got {len(x)}")
    return x.mean(axis=0), np.atleast_2d(np.cov(x, rowvar=False))


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray,
                     eps: float = 1e-6) -> float:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2): |μ1 − μ2|² + tr(Σ1 + Σ2 − 2 (Σ1 Σ2)^½).

    Squared distance, as in FID and SAMP. `scipy.linalg.sqrtm`; when the product is singular (a
    non-finite root), `eps`·I is added to both covariances; a small imaginary part from round-off is
    dropped (a large one raises). The result is clipped at 0.
    """
    from scipy import linalg

    mu1, mu2 = np.atleast_1d(np.asarray(mu1, np.float64)), np.atleast_1d(np.asarray(mu2, np.float64))
    s1, s2 = np.atleast_2d(np.asarray(sigma1, np.float64)), np.atleast_2d(np.asarray(sigma2, np.float64))
    f = len(mu1)
    if mu2.shape != (f,) or s1.shape != (f, f) or s2.shape != (f, f):
        raise MetricInputError(f"Fréchet distance: means {mu1.shape}, {mu2.shape} and covariances {s1.shape}, "
                               f"{s2.shape} must be (F,) and (F, F) with one F")
    diff = mu1 - mu2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sqrtm warns on singular input; handled below
        covmean = linalg.sqrtm(s1 @ s2)
        if not np.isfinite(covmean).all():
            offset = np.eye(f) * eps
            covmean = linalg.sqrtm((s1 + offset) @ (s2 + offset))
    covmean = np.asarray(covmean)
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3 * max(1.0, np.abs(covmean).max())):
            raise MetricInputError("Fréchet distance: the covariance product has a large imaginary square root; "
                                   "check that both covariances are symmetric positive semi-definite")
        covmean = covmean.real
    return float(max(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean), 0.0))


def fd(synth: np.ndarray, real: np.ndarray) -> float:
    """Fréchet distance between Gaussian fits of synthesized `synth (N, F)` and ground-truth `real (M, F)` frames."""
    return frechet_distance(*gaussian_fit(synth), *gaussian_fit(real))


def feet_from_vertices(vertices: np.ndarray, parts: dict[str, np.ndarray],
                       names: Sequence[str] = ("left_foot", "right_foot")) -> np.ndarray:
    """Foot points `(T, 2, 3)` from body vertices `(T, V, 3)`: per foot part, centroid x, y and lowest z.

    The centroid moves with the foot as a whole (no jumps from heel to toe); the lowest z is the sole's
    height above the floor. `parts` is `BodyModel.parts`.
    """
    v = _finite(vertices, "vertices", 3)
    out = []
    for name in names:
        idx = np.asarray(parts[name])
        out.append(np.concatenate([v[:, idx, :2].mean(1), v[:, idx, 2].min(1, keepdims=True)], axis=1))
    return np.stack(out, axis=1)


def foot_skating(feet: np.ndarray, fps: float, floor_z: float = 0.0, height_threshold_m: float = 0.05) -> float:
    """Mean horizontal speed (m/s) of feet in contact: `feet (T, K, 3)` world positions of K foot points.

    A foot is in contact over the step t → t+1 when its height above `floor_z` is at most
    `height_threshold_m` at both frames; the metric is the mean of |Δxy|·fps over all such (step, foot)
    pairs, and 0.0 when no foot is ever in contact. Use `feet_from_vertices` for sole points; joints
    (ankles) work with a threshold raised by their height above the sole.
    """
    f = _finite(feet, "feet", 3)
    if f.shape[2] != 3 or not fps > 0:
        raise MetricInputError(f"feet must be (T, K, 3) and fps > 0, got {f.shape} and fps={fps!r}")
    if len(f) < 2:
        return 0.0
    low = (f[:, :, 2] - floor_z) <= height_threshold_m  # (T, K)
    stance = low[:-1] & low[1:]
    if not stance.any():
        return 0.0
    speed = np.linalg.norm(np.diff(f[:, :, :2], axis=0), axis=2) * fps  # (T-1, K)
    return float(speed[stance].mean())


def max_frame_jump_m(transl: np.ndarray) -> float:
    """Largest displacement (m) between consecutive frames of `transl (T, 3)`; 0 for one frame."""
    t = _finite(transl, "transl", 2)
    if len(t) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(t, axis=0), axis=1).max())
