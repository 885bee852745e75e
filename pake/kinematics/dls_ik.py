"""Damped-least-squares IK of the arm alone, a few steps at a time: the arm controller of VBC
(Liu et al. 2024, "Visual Whole-Body Control"), the decoupled baseline of docs/baselines.md.

One step is Δq = Jᵀ(JJᵀ + λ²I)⁻¹·e on the arm's own chain (arm base → EE, the torso held where
it is), e the 6-D pose error (position; rotation vector of R*·Rᵀ), the result clamped to the
arm's joint limits. VBC takes one such step per control step from the measured joints, never a
converged solve from scratch: the arm follows the local gradient of its error, so it stops in
local minima and at joint limits that a posture chosen for the whole body (PAKE's KNF) avoids.

The chain is :class:`PartialChain` with the torso DoFs at zero, where H is the trunk frame; the
Jacobian is its analytical one (:func:`pake.knf.refine.pose_jacobian`). A DLS step does not
depend on the frame it is solved in (rotating e and J's rows alike leaves Δq unchanged), so the
trunk frame stands for the arm's base frame (the arm mount is a fixed joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pake.kinematics.fk import PartialChain
from pake.kinematics.rotations import euler_rp_to_matrix
from pake.knf.refine import pose_jacobian, rotation_error
from pake.robot.spec import TORSO_REF_NAMES, RobotSpec

DAMPING = 0.05  # λ of Δq = Jᵀ(JJᵀ + λ²I)⁻¹·e (VBC, Liu et al. 2024: its arm IK)
N_TORSO = len(TORSO_REF_NAMES)  # the torso DoFs in front of the arm joints in a partial reference


def dls_step(jac: torch.Tensor, err: torch.Tensor, damping: float = DAMPING) -> torch.Tensor:
    """Δq = Jᵀ(JJᵀ + λ²I)⁻¹·e of Jacobians (N, 6, n) and errors (N, 6): (N, n)."""
    a = jac @ jac.transpose(-1, -2) + damping**2 * torch.eye(jac.shape[-2], dtype=jac.dtype)
    return (jac.transpose(-1, -2) @ torch.linalg.solve(a, err.unsqueeze(-1))).squeeze(-1)


def target_in_base(
    torso: torch.Tensor, p_target: torch.Tensor, r_target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """EE targets given in H (N, 3), (N, 3, 3) → in the trunk frame, for trunks at ``torso`` (N, 3):
    (height, roll, pitch) in H, T_H←trunk = Trans(0, 0, h)·R_y(pitch)·R_x(roll) (docs/design.md)."""
    r_base = euler_rp_to_matrix(torso[:, 1], torso[:, 2])
    offset = p_target.clone()
    offset[:, 2] = offset[:, 2] - torso[:, 0]
    r_t = r_base.transpose(-1, -2)
    return (r_t @ offset.unsqueeze(-1)).squeeze(-1), r_t @ r_target


@dataclass(frozen=True)
class ArmIK:
    """The arm chain (trunk → EE) and the arm's joint limits of a robot spec."""

    chain: PartialChain
    low: torch.Tensor  # (n_arm,) float64
    high: torch.Tensor

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> ArmIK:
        low = torch.as_tensor(spec.ref_low[N_TORSO:], dtype=torch.float64)
        high = torch.as_tensor(spec.ref_high[N_TORSO:], dtype=torch.float64)
        return cls(PartialChain.from_spec(spec), low, high)

    def _reference(self, q_arm: torch.Tensor) -> torch.Tensor:
        """Arm joints (N, n_arm) as partial references with the torso DoFs at zero (H = trunk)."""
        return torch.cat((q_arm.new_zeros((q_arm.shape[0], N_TORSO)), q_arm), dim=-1)

    def pos_rot(self, q_arm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """EE position (N, 3) and rotation (N, 3, 3) in the trunk frame."""
        return self.chain.pos_rot(self._reference(q_arm))

    def error(self, q_arm: torch.Tensor, p_target: torch.Tensor, r_target: torch.Tensor) -> torch.Tensor:
        """6-D pose error (N, 6) of postures against targets in the trunk frame: position [m],
        then the rotation vector of R*·Rᵀ [rad]."""
        p, r = self.pos_rot(q_arm)
        return torch.cat((p_target - p, rotation_error(r, r_target)), dim=-1)

    def solve(
        self,
        q_arm: torch.Tensor,
        p_target: torch.Tensor,
        r_target: torch.Tensor,
        iterations: int,
        damping: float = DAMPING,
    ) -> torch.Tensor:
        """``iterations`` DLS steps from ``q_arm`` (N, n_arm) towards targets in the trunk frame,
        each clamped to the joint limits (so the result is within them, whatever the start)."""
        q = q_arm.to(torch.float64).clamp(self.low, self.high)
        p_target, r_target = p_target.to(torch.float64), r_target.to(torch.float64)
        for _ in range(iterations):
            p, r, jac = pose_jacobian(self.chain, self._reference(q))
            err = torch.cat((p_target - p, rotation_error(r, r_target)), dim=-1)
            q = (q + dls_step(jac[:, :, N_TORSO:], err, damping)).clamp(self.low, self.high)
        return q
