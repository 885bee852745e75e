"""UMI's reward: its shaped EE-pose term plus the LLC's regularisers, declared once each.

The task term (Umi-on-Legs, Ha et al. 2024) is r_ee = 4 · exp(−e_p² / σ_p) · exp(−e_o / σ_o):
e_p = ‖p_ee − p*‖ [m] and e_o the geodesic angle between R_ee and R* [rad], both in H; the 4 is
its weight (UMI's pose reward scale), σ_p and σ_o shrink with the σ curriculum
(:mod:`pake.umi.curriculum`). The regularisers are the LLC's term functions
(:mod:`pake.mdp.rewards`) declared with the same :func:`~pake.mdp.rewards.term`, at the LLC's
weights with λ_c = 1 (UMI has no command curriculum). The LLC's torso-posture and nominal-pose
terms are left out: they pull towards a torso command and a nominal posture UMI does not have,
and reaching needs both to move. Combined as the LLC's reward, r = r_pos · exp(0.1 · r_neg)
(our choice, so that the regularisers keep their LLC scale; UMI sums its terms).

With no velocity command every UMI episode counts as standing for the LLC's terms: the airtime
term then pays the share of feet on the ground, as it does in the LLC's standing episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pake.eval.metrics import orientation_error, position_error
from pake.mdp import rewards as R
from pake.mdp.context import StepContext
from pake.mdp.rewards import term

# Umi-on-Legs, Ha et al. 2024: the pose reward's scale, and its initial σ level (released config).
UMI_POSE_SCALE = 4.0
UMI_SIGMA_POS0 = 1.0  # m²
UMI_SIGMA_ORN0 = 4.0  # rad


def ee_pose_kernel(pos_err, orn_err, sigma_pos: float, sigma_orn: float) -> np.ndarray:
    """exp(−e_p² / σ_p) · exp(−e_o / σ_o): 1 on the target, of errors (floats or arrays)."""
    return np.exp(-np.square(pos_err) / sigma_pos) * np.exp(-np.asarray(orn_err) / sigma_orn)


def umi_ee_pose(ctx: StepContext, sigma_pos: float = UMI_SIGMA_POS0, sigma_orn: float = UMI_SIGMA_ORN0) -> np.ndarray:
    """UMI's EE kernel of the current EE pose against the current target (``ctx.cmd.ee_*``), in H."""
    e_p = position_error(ctx.ee_pos_h, ctx.cmd.ee_pos)
    e_o = orientation_error(ctx.ee_rot_h, ctx.cmd.ee_rot)
    return ee_pose_kernel(e_p, e_o, sigma_pos, sigma_orn)


@dataclass
class UmiRewardConfig:
    """One field per term (its weight; 0 switches it off), then the EE kernel's widths at the
    curriculum's level 0 (the σ curriculum replaces them at later levels)."""

    ee_pose: float = term(
        umi_ee_pose, "pos", UMI_POSE_SCALE, params={"sigma_pos": "sigma_pos", "sigma_orn": "sigma_orn"}
    )
    airtime: float = term(R.airtime, "pos", 2.0)
    foot_slip: float = term(R.foot_slip, "neg", 0.5)
    base_regularization: float = term(R.base_regularization, "neg", 2.0)
    torque: float = term(R.torque, "neg", 2e-4)
    joint_velocity: float = term(R.joint_velocity, "neg", 2e-3)
    joint_acceleration: float = term(R.joint_acceleration, "neg", 5e-7)
    action_smoothness: float = term(R.action_smoothness, "neg", 0.1)  # the action rate, as the LLC's
    sigma_pos: float = UMI_SIGMA_POS0
    sigma_orn: float = UMI_SIGMA_ORN0
