"""Normalisation of the KNF's data x and condition c, and validation of pose inputs.

x: each partial-reference column is mapped affinely from the spec's [lo, hi] to [−1, 1]
(centred; IKFlow's max(|lo|, |hi|) scaling is not, which is poor for h ∈ [0.30, 0.50]).

c (condition encoding): EE position standardised with the dataset's mean/std, and the EE
orientation as the first two columns of its rotation matrix ("rot6d", Zhou et al. 2019).
Why not the canonical quaternion (w ≥ 0)? Its sign flip makes it discontinuous at w = 0, i.e.
at every 180° rotation, and 11 % of the local dataset's poses have w < 0.1: nearby targets there
would get conditions far apart. rot6d is continuous everywhere, the same for q and −q, and its
entries already lie in [−1, 1]; two more inputs cost nothing next to a hidden layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pake.errors import PakeError
from pake.kinematics.rotations import quat_to_matrix
from pake.robot import RobotSpec

POSE_DIM = 7  # (x, y, z, qw, qx, qy, qz) in the heading frame H
COND_DIM = 3 + 6  # position + rot6d, before the SoftFlow noise level
UNIT_TOL = 1e-3  # |‖q‖ − 1| above this is a caller error, not round-off


def rot6d(quat: torch.Tensor) -> torch.Tensor:
    """(N, 4) unit quaternions → (N, 6): the first two columns of R, column by column."""
    r = quat_to_matrix(quat)
    return torch.cat((r[..., :, 0], r[..., :, 1]), dim=-1)


@dataclass(frozen=True)
class Normalizer:
    """The affine maps of x and c; stored in the KNF artifact with the weights."""

    q_low: tuple[float, ...]
    q_high: tuple[float, ...]
    pos_mean: tuple[float, ...]  # (3,): x, y, z
    pos_std: tuple[float, ...]  # (3,)

    @classmethod
    def from_dataset(cls, spec: RobotSpec, pose_stats: dict) -> Normalizer:
        """x from the spec's limits, positions from the dataset's column statistics."""
        return cls(
            tuple(map(float, spec.ref_low)),
            tuple(map(float, spec.ref_high)),
            tuple(map(float, pose_stats["mean"][:3])),
            tuple(max(float(s), 1e-6) for s in pose_stats["std"][:3]),
        )

    def to_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in ("q_low", "q_high", "pos_mean", "pos_std")}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        return cls(*(tuple(float(v) for v in d[k]) for k in ("q_low", "q_high", "pos_mean", "pos_std")))

    def _t(self, name: str, like: torch.Tensor) -> torch.Tensor:
        return torch.tensor(getattr(self, name), dtype=like.dtype, device=like.device)

    def x_from_q(self, q: torch.Tensor) -> torch.Tensor:
        lo, hi = self._t("q_low", q), self._t("q_high", q)
        return (q - lo) * (2.0 / (hi - lo)) - 1.0

    def q_from_x(self, x: torch.Tensor) -> torch.Tensor:
        lo, hi = self._t("q_low", x), self._t("q_high", x)
        return lo + (x + 1.0) * (0.5 * (hi - lo))

    def condition(self, pose: torch.Tensor) -> torch.Tensor:
        """(N, 7) poses → (N, 9) normalised condition (without the SoftFlow column)."""
        pos = (pose[:, :3] - self._t("pos_mean", pose)) / self._t("pos_std", pose)
        return torch.cat((pos, rot6d(pose[:, 3:])), dim=-1)


def check_poses(poses: np.ndarray | torch.Tensor, what: str = "poses") -> torch.Tensor:
    """Validate caller poses: (M, 7) finite, unit quaternion; returns them as float tensors."""
    arr = poses if isinstance(poses, torch.Tensor) else torch.as_tensor(np.asarray(poses))
    if arr.ndim != 2 or arr.shape[1] != POSE_DIM:
        raise PakeError(f"{what}: expected an (M, 7) array of (x, y, z, qw, qx, qy, qz), got shape {tuple(arr.shape)}")
    if not (arr.is_floating_point() or arr.dtype in (torch.int32, torch.int64)):
        raise PakeError(f"{what}: expected numbers, got dtype {arr.dtype}")
    arr = arr if arr.is_floating_point() else arr.double()
    if not bool(torch.isfinite(arr).all()):
        bad = int((~torch.isfinite(arr)).any(dim=1).nonzero()[0, 0])
        raise PakeError(f"{what}: row {bad} is not finite")
    norm = arr[:, 3:].norm(dim=1)
    off = (norm - 1.0).abs()
    if bool((off > UNIT_TOL).any()):
        bad = int(off.argmax())
        raise PakeError(
            f"{what}: row {bad} has a non-unit quaternion (norm {float(norm[bad]):.4g}); "
            "expected (qw, qx, qy, qz) with norm 1"
        )
    return arr
