"""Tracking metrics (docs/design.md), computed the same way for every method.

Per step: EE position error ‖p − p*‖ and geodesic orientation error in H, planar velocity error
‖v_xy − v*_xy‖ and yaw-rate error |ω_z − ω*_z|. An episode's error is the mean over its window
after the settling time; tables report mean ± std, median and p90 across episodes. Methods are
compared on identical episodes by the mean of their paired per-episode differences, with a
percentile-bootstrap confidence interval over episodes. The feasible workspace is the volume of
the convex hull of the targets whose episodes meet a threshold, less the part of that hull inside
the torso box (a region the EE cannot occupy, whatever the targets).
"""

from __future__ import annotations

import numpy as np

# Feasible-workspace thresholds (paper Sec. IV-B.3): name → (max position error [m], max ori [rad]).
WORKSPACE_THRESHOLDS = {
    "pos<0.10": (0.10, np.inf),
    "pos<0.05": (0.05, np.inf),
    "ori<0.20": (np.inf, 0.20),
    "pos<0.10&ori<0.20": (0.10, 0.20),
}
# An episode succeeds when it does not fall and meets both workspace thresholds (Sec. IV-B.3).
SUCCESS_THRESHOLD = "pos<0.10&ori<0.20"
BOOTSTRAP_RESAMPLES = 10_000  # resamples of the episodes for a percentile-bootstrap interval
CI_LEVEL = 0.95  # coverage of the reported confidence intervals
BOOTSTRAP_CHUNK = 1_000_000  # resampled values held in memory at once (episodes × resamples)
MIN_INTERIOR = 1e-9  # m: a hull ∩ box region whose inscribed ball is thinner than this has no volume


def position_error(p: np.ndarray, p_target: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(p) - np.asarray(p_target), axis=-1)


def orientation_error(r: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """arccos((tr(R*ᵀ R) − 1)/2) for (…, 3, 3) rotations."""
    tr = np.einsum("...ij,...ij->...", np.asarray(r_target), np.asarray(r))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def planar_velocity_error(v: np.ndarray, v_target: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(v)[..., :2] - np.asarray(v_target)[..., :2], axis=-1)


def yaw_rate_error(wz: np.ndarray, wz_target: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(wz) - np.asarray(wz_target))


def episode_mean(per_step: np.ndarray, settle_steps: int) -> float:
    """Mean over the evaluation window (steps after settling); NaN if the episode ended before."""
    window = np.asarray(per_step, dtype=float)[settle_steps:]
    return float(window.mean()) if len(window) else float("nan")


def summarize(values) -> dict:
    """mean ± std, median and p90 across episodes (NaNs — episodes that never left settling — dropped)."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if not len(v):
        return {"mean": None, "std": None, "median": None, "p90": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "n": int(len(v)),
    }


def succeeded(fell: np.ndarray, pos_err: np.ndarray, ori_err: np.ndarray) -> np.ndarray:
    """Per episode: no fall and both thresholds met (a NaN error meets none)."""
    pmax, omax = WORKSPACE_THRESHOLDS[SUCCESS_THRESHOLD]
    with np.errstate(invalid="ignore"):
        return ~np.asarray(fell, bool) & (np.asarray(pos_err, float) < pmax) & (np.asarray(ori_err, float) < omax)


def paired_bootstrap(
    diffs, seed: int, resamples: int = BOOTSTRAP_RESAMPLES, level: float = CI_LEVEL
) -> list[dict[str, float | int | bool | None]]:
    """Per column of ``diffs`` (episodes × compared series; a vector is one column): the mean of
    the paired per-episode differences and its percentile-bootstrap interval. The episodes are
    resampled with replacement, the same resamples for every column (the pairs kept), so the
    interval reflects how much each mean depends on which targets were drawn; ``seed`` makes it
    reproducible. NaNs are left out of their column's means."""
    d = np.asarray(diffs, dtype=float)
    d = d[:, None] if d.ndim == 1 else d
    n, cols = d.shape
    finite = np.isfinite(d)
    values, weights = np.where(finite, d, 0.0), finite.astype(float)
    means = np.empty((resamples, cols))
    rng = np.random.default_rng(seed)
    per_chunk = max(1, BOOTSTRAP_CHUNK // max(1, n))
    for start in range(0, resamples if n else 0, per_chunk):
        k = min(per_chunk, resamples - start)
        # How often each episode is drawn in each resample: the resampled means are two products.
        draws = rng.integers(0, n, size=(k, n)) + n * np.arange(k)[:, None]
        counts = np.bincount(draws.ravel(), minlength=k * n).reshape(k, n).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            means[start : start + k] = (counts @ values) / (counts @ weights)
    tail = 100.0 * (1.0 - level) / 2.0
    out: list[dict[str, float | int | bool | None]] = []
    for c in range(cols):
        kept = means[:, c][np.isfinite(means[:, c])] if n else means[:0, c]
        if not finite[:, c].any() or not len(kept):
            out.append({"mean": None, "lo": None, "hi": None, "n": 0, "excludes_zero": False})
            continue
        lo, hi = (float(v) for v in np.percentile(kept, [tail, 100.0 - tail]))
        out.append(
            {
                "mean": float(d[finite[:, c], c].mean()),
                "lo": lo,
                "hi": hi,
                "n": int(finite[:, c].sum()),
                "excludes_zero": bool(lo > 0.0 or hi < 0.0),
            }
        )
    return out


def inside_box(points: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    return np.all(np.abs(np.asarray(points) - center) <= np.asarray(size) / 2.0, axis=-1)


def _box_halfspaces(center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The box as halfspaces [A | b] with A x + b ≤ 0 inside (scipy's convention)."""
    lo, hi = np.asarray(center) - np.asarray(size) / 2.0, np.asarray(center) + np.asarray(size) / 2.0
    eye = np.eye(3)
    return np.vstack([np.hstack([eye, -hi[:, None]]), np.hstack([-eye, lo[:, None]])])


def _bounded_volume(halfspaces: np.ndarray) -> float:
    """Volume of the bounded convex region {x : A x + b ≤ 0}; 0 if it has no interior. Its
    intersection vertices need a point strictly inside: the centre of the largest inscribed ball
    (a linear programme)."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    a, b = halfspaces[:, :-1], halfspaces[:, -1]
    dim = a.shape[1]
    res = linprog(
        np.r_[np.zeros(dim), -1.0],
        A_ub=np.hstack([a, np.linalg.norm(a, axis=1, keepdims=True)]),
        b_ub=-b,
        bounds=[(None, None)] * dim + [(0.0, None)],
    )
    if res.status != 0 or res.x[-1] <= MIN_INTERIOR:
        return 0.0
    try:
        return float(ConvexHull(HalfspaceIntersection(halfspaces, res.x[:dim]).intersections).volume)
    except QhullError:
        return 0.0


def hull_volume_outside_box(points: np.ndarray, box_center: np.ndarray, box_size: np.ndarray) -> float:
    """volume(hull) − volume(hull ∩ box) [m³] of the convex hull of ``points``: the box (the torso)
    is a region subtracted from the hull, not a filter on the points, so a hull spanning the
    torso loses exactly the torso's share of it."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) < 4:
        return 0.0
    try:
        hull = ConvexHull(pts)
    except QhullError:  # degenerate (coplanar) point sets have no volume
        return 0.0
    inside = _bounded_volume(np.vstack([hull.equations, _box_halfspaces(box_center, box_size)]))
    return max(0.0, float(hull.volume) - inside)


def feasible_workspace(
    targets: np.ndarray,
    pos_err: np.ndarray,
    ori_err: np.ndarray,
    torso_center: np.ndarray,
    torso_size: np.ndarray,
) -> dict[str, float]:
    """Per threshold: the hull volume [m³] of the EE targets meeting it, the torso box subtracted
    (:func:`hull_volume_outside_box`); NaN errors (and the caller's fallen episodes, passed as
    inf) meet none."""
    out = {}
    with np.errstate(invalid="ignore"):
        for name, (pmax, omax) in WORKSPACE_THRESHOLDS.items():
            ok = (np.asarray(pos_err, float) < pmax) & (np.asarray(ori_err, float) < omax)
            out[name] = hull_volume_outside_box(np.asarray(targets)[ok], torso_center, torso_size)
    return out
