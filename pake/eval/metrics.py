"""Tracking metrics (docs/design.md), computed the same way for every method.

Per step: EE position error ‖p − p*‖ and geodesic orientation error in H, planar velocity error
‖v_xy − v*_xy‖ and yaw-rate error |ω_z − ω*_z|. An episode's error is the mean over its window
after the settling time; tables report mean ± std, median and p90 across episodes. The feasible
workspace is the convex-hull volume of the targets whose episodes meet a threshold.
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


def inside_box(points: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    return np.all(np.abs(np.asarray(points) - center) <= np.asarray(size) / 2.0, axis=-1)


def feasible_workspace(
    targets: np.ndarray,
    pos_err: np.ndarray,
    ori_err: np.ndarray,
    torso_center: np.ndarray,
    torso_size: np.ndarray,
) -> dict[str, float]:
    """Convex-hull volume [m³] of the EE targets meeting each threshold, torso-box targets excluded."""
    from scipy.spatial import ConvexHull, QhullError

    keep = ~inside_box(targets, torso_center, torso_size)
    out = {}
    for name, (pmax, omax) in WORKSPACE_THRESHOLDS.items():
        ok = keep & (np.asarray(pos_err) < pmax) & (np.asarray(ori_err) < omax)
        pts = np.asarray(targets)[ok]
        try:
            out[name] = float(ConvexHull(pts).volume) if len(pts) >= 4 else 0.0
        except QhullError:  # degenerate (coplanar) point sets have no volume
            out[name] = 0.0
    return out
