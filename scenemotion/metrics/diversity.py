"""Anchor diversity (paper §4, Table 1): seeded K-means over interaction anchors, cluster-size entropy and
mean distance to the assigned centre. Used by the evaluation of stage 1 (`scenemotion.anchors`).

Features (`anchor_features`, `placement_features`) are built unscaled, the way the paper and
`benchmarks/anchors.py` cluster them: θ is the pose code as is (6D per bone, values in [-1, 1]), t the
pelvis position in metres, φ the heading as (cos φ, sin φ) so that headings near ±π are close. No
standardisation: distances mix unitless 6D entries, metres and unit-circle coordinates, as the paper's
(θ, t, φ) does; numbers compare only between methods clustered on the same features.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scenemotion.errors import MetricInputError


def _as_2d(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        raise MetricInputError(f"{name} must be a non-empty (N, F) array, got shape {a.shape}; "
                               "stack one feature row per sample")
    if not np.isfinite(a).all():
        raise MetricInputError(f"{name} holds NaN or inf; drop or fix those samples first")
    return a


def _sq_dists(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (N, K) between rows of x (N, F) and c (K, F), clipped at 0."""
    d = (x * x).sum(1)[:, None] - 2.0 * x @ c.T + (c * c).sum(1)[None, :]
    return np.maximum(d, 0.0)


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy k-means++ seeding (2 + ln k candidates per step, the best kept), centres (k, F)."""
    n = len(x)
    trials = 2 + int(np.log(k))
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    closest = _sq_dists(x, centres[:1])[:, 0]
    for c in range(1, k):
        total = closest.sum()
        if total <= 0:  # every point coincides with a centre: duplicates are all that is left
            cand = rng.integers(n, size=trials)
        else:
            cand = np.searchsorted(np.cumsum(closest), rng.random(trials) * total)
            cand = np.minimum(cand, n - 1)
        cand_d = np.minimum(closest[None, :], _sq_dists(x, x[cand]).T)  # (trials, N)
        best = int(np.argmin(cand_d.sum(1)))
        centres[c] = x[cand[best]]
        closest = cand_d[best]
    return centres


def _lloyd(x: np.ndarray, centres: np.ndarray, iters: int, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    labels = np.argmin(_sq_dists(x, centres), 1)
    for _ in range(iters):
        new = centres.copy()
        counts = np.bincount(labels, minlength=len(centres))
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, x)
        full = counts > 0
        new[full] = sums[full] / counts[full, None]
        if not full.all():  # an empty cluster takes the point farthest from its centre
            far = np.argsort(-((x - new[labels]) ** 2).sum(1))
            for j, i in zip(np.flatnonzero(~full), far):
                new[j] = x[i]
        shift = float(((new - centres) ** 2).sum())
        centres = new
        new_labels = np.argmin(_sq_dists(x, centres), 1)
        if np.array_equal(new_labels, labels) and shift <= tol:
            labels = new_labels
            break
        labels = new_labels
    inertia = float(((x - centres[labels]) ** 2).sum())
    return centres, labels, inertia


def kmeans(x: np.ndarray, k: int = 20, seed: int = 0, iters: int = 300, n_init: int = 10,
           tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """K-means of rows `x (N, F)`: `(centres (k', F), labels (N,))` with `k' = min(k, N)`.

    Greedy k-means++ seeding and Lloyd iterations (at most `iters`), `n_init` restarts drawn in turn from
    one `numpy.random.default_rng(seed)`; the restart with the lowest inertia (sum of squared distances)
    wins. `tol` is relative to the mean per-feature variance, as in scikit-learn. Same inputs and seed,
    same output.
    """
    x = _as_2d(x, "kmeans features x")
    if k < 1 or iters < 1 or n_init < 1:
        raise MetricInputError(f"kmeans: k={k}, iters={iters}, n_init={n_init}; each must be >= 1")
    k = min(int(k), len(x))
    rng = np.random.default_rng(seed)
    abs_tol = tol * float(x.var(0).mean())
    best: tuple[np.ndarray, np.ndarray, float] | None = None
    for _ in range(n_init):
        run = _lloyd(x, _kmeans_pp(x, k, rng), iters, abs_tol)
        if best is None or run[2] < best[2]:
            best = run
    assert best is not None
    return best[0], best[1]


def cluster_entropy(labels: np.ndarray) -> float:
    """Entropy (nats) of the cluster-size distribution of `labels (N,)`: −Σ p ln p over non-empty clusters."""
    labels = np.asarray(labels)
    if labels.ndim != 1 or labels.size == 0:
        raise MetricInputError(f"cluster labels must be a non-empty (N,) array, got shape {labels.shape}")
    _, sizes = np.unique(labels, return_counts=True)
    p = sizes / sizes.sum()
    return float(-(p * np.log(p)).sum())


def mean_distance_to_centre(x: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> float:
    """Mean Euclidean distance from each row of `x (N, F)` to its assigned centre `centres[labels] (N, F)`."""
    x = _as_2d(x, "features x")
    centres = _as_2d(centres, "centres")
    labels = np.asarray(labels)
    if labels.shape != (len(x),) or centres.shape[1] != x.shape[1]:
        raise MetricInputError(f"labels {labels.shape} / centres {centres.shape} do not match features {x.shape}")
    return float(np.linalg.norm(x - centres[labels], axis=1).mean())


def anchor_diversity(features: np.ndarray, k: int = 20, seed: int = 0, n_init: int = 10) -> dict[str, float]:
    """Paper's Table 1 cell pair for one set of anchors `features (N, F)`.

    `{"entropy": nats of the K-means cluster sizes (ceiling ln k), "mean_distance": mean distance to the
    assigned centre, in feature units}`; K-means as `kmeans(features, k, seed)`.
    """
    centres, labels = kmeans(features, k, seed, n_init=n_init)
    return {"entropy": cluster_entropy(labels), "mean_distance": mean_distance_to_centre(features, centres, labels)}


def placement_features(transl: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(t, φ) features `(N, 5)`: pelvis position `transl (N, 3)` (m), then cos φ, sin φ of `yaw (N,)` (radians)."""
    t = np.asarray(transl, dtype=np.float64)
    y = np.asarray(yaw, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3 or y.shape != (len(t),):
        raise MetricInputError(f"transl must be (N, 3) and yaw (N,), got {t.shape} and {y.shape}")
    return np.concatenate([t, np.cos(y)[:, None], np.sin(y)[:, None]], axis=1)


def anchor_features(pose: np.ndarray, transl: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(θ, t, φ) features `(N, D + 5)`: pose code `pose (N, D)` unscaled, then `placement_features(transl, yaw)`."""
    p = np.asarray(pose, dtype=np.float64)
    if p.ndim != 2 or len(p) != len(np.asarray(transl)):
        raise MetricInputError(f"pose must be (N, D) with one row per transl row, got {p.shape}")
    return np.concatenate([p, placement_features(transl, yaw)], axis=1)


def features_from_anchors(anchors: Any, action: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`(anchor_features, placement_features)` of an `scenemotion.anchors.Anchors` (arrays (K, N, ...)).

    All K samples × N anchors are pooled, or only the anchors whose action is `action`.
    """
    pose = np.asarray(anchors.pose)
    keep = np.ones(pose.shape[1], bool) if action is None else np.array([a == action for a in anchors.actions])
    if not keep.any():
        raise MetricInputError(f"no anchor has action {action!r}; the anchors have {sorted(set(anchors.actions))}")
    d = pose.shape[-1]
    p = pose[:, keep].reshape(-1, d)
    t = np.asarray(anchors.transl)[:, keep].reshape(-1, 3)
    y = np.asarray(anchors.yaw)[:, keep].reshape(-1)
    return anchor_features(p, t, y), placement_features(t, y)
