"""KNF accuracy and diversity metrics (docs/design.md#metrics; IKFlow's protocol: docs/knf.md#evaluation-protocol)."""

from __future__ import annotations

import torch

from pake.kinematics import PartialChain
from pake.kinematics.rotations import quat_angle


def pose_errors(chain: PartialChain, q: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Position error [m] and geodesic rotation error [rad] of FK(q) against target poses (N, 7).

    Computed in float64: the FK is exact to round-off there, so the float32 floor (≈ 0.06° for
    the arccos form) does not hide sub-0.1° refinement results.
    """
    pose = chain.pose(q.double())
    target = target.double()
    pos = (pose[:, :3] - target[:, :3]).norm(dim=-1)
    rot = quat_angle(pose[:, 3:], target[:, 3:] / target[:, 3:].norm(dim=-1, keepdim=True))
    return pos, rot


def stats(values: torch.Tensor, scale: float = 1.0) -> dict[str, float]:
    """mean / median / p90 / p99 / max of a 1-D tensor, times ``scale`` (e.g. 1e3 for mm)."""
    v = values.double().flatten() * scale
    qs = torch.quantile(v, torch.tensor([0.5, 0.9, 0.99], dtype=v.dtype)) if v.numel() else torch.zeros(3)
    return {
        "mean": float(v.mean()),
        "median": float(qs[0]),
        "p90": float(qs[1]),
        "p99": float(qs[2]),
        "max": float(v.max()),
    }


def mean_pairwise_distance(x: torch.Tensor) -> torch.Tensor:
    """(M, K, d) → (M,): mean Euclidean distance over the K·(K−1)/2 pairs of each row's samples."""
    k = x.shape[1]
    d = torch.cdist(x.double(), x.double())
    return d.sum(dim=(1, 2)) / (k * (k - 1))


def diversity(q: torch.Tensor, blocks: dict[str, slice]) -> dict[str, float]:
    """Mean pairwise distance of the K solutions per pose, per block of the partial reference."""
    return {name: float(mean_pairwise_distance(q[..., sl]).mean()) for name, sl in blocks.items()}


def outside_limits(q: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> float:
    """Fraction of solutions with at least one coordinate outside [low, high]."""
    bad = (q < low) | (q > high)
    return float(bad.any(dim=-1).double().mean())
