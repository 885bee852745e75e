"""EE target trajectories: third-order rational Bézier curves (paper Sec. III-D.2).

Control-point positions come from FK of uniformly sampled partial references (so every point is
kinematically reachable), weights are uniform in [1, 2000], and the orientation is the slerp
between the first and last control points' orientations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pake.kinematics import PartialChain
from pake.robot import RobotSpec

WEIGHT_RANGE = (1.0, 2000.0)  # Sec. III-D.2
_BINOMIAL = np.array([1.0, 3.0, 3.0, 1.0])


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (w, x, y, z) along the shorter arc; s ∈ [0, 1]."""
    s = np.asarray(s, dtype=float)[..., None]
    if np.dot(q0, q1) < 0.0:
        q1 = -q1
    cos = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if cos > 0.9995:  # nearly parallel: normalised lerp is exact to round-off
        q = (1 - s) * q0 + s * q1
    else:
        theta = np.arccos(cos)
        q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


@dataclass(frozen=True)
class RationalBezier:
    """A pose trajectory over [0, duration] seconds: rational cubic position, slerped orientation."""

    points: np.ndarray  # (4, 3) control points in H
    weights: np.ndarray  # (4,)
    quat_start: np.ndarray  # (4,) w, x, y, z
    quat_end: np.ndarray
    duration: float

    def _s(self, t) -> np.ndarray:
        return np.clip(np.asarray(t, dtype=float) / self.duration, 0.0, 1.0)

    def position(self, t) -> np.ndarray:
        s = self._s(t)[..., None]
        k = np.arange(4)
        basis = _BINOMIAL * s**k * (1 - s) ** (3 - k) * self.weights  # (…, 4)
        return (basis @ self.points) / basis.sum(-1, keepdims=True)

    def orientation(self, t) -> np.ndarray:
        return slerp(self.quat_start, self.quat_end, self._s(t))

    def pose(self, t) -> np.ndarray:
        """(…, 7): x, y, z, qw, qx, qy, qz in H."""
        return np.concatenate((self.position(t), self.orientation(t)), axis=-1)


def uniform_references(spec: RobotSpec, rng: np.random.Generator, n: int) -> np.ndarray:
    """n partial references uniform within the spec's ranges (as the dataset samples them)."""
    return spec.ref_low + (spec.ref_high - spec.ref_low) * rng.random((n, spec.ref_dim))


def sample_trajectory(
    chain: PartialChain,
    spec: RobotSpec,
    rng: np.random.Generator,
    duration: float,
    weights: tuple[float, float] = WEIGHT_RANGE,
) -> RationalBezier:
    q = uniform_references(spec, rng, 4)
    with torch.no_grad():
        poses = chain.pose(torch.as_tensor(q)).numpy()
    return RationalBezier(
        points=poses[:, :3],
        weights=rng.uniform(*weights, 4),
        quat_start=poses[0, 3:],
        quat_end=poses[3, 3:],
        duration=duration,
    )
