"""Decode-time clearance: references whose arm is in the body are moved out of it along the
EE pose's null space (beyond the paper; docs/knf.md).

The KNF's dataset holds no arm-in-body references, yet a decode may still put the arm into the
body where the flow's mass leaks across the boundary. A partial reference has three more
coordinates than the EE pose (torso height, roll, pitch and six arm joints against a 6-D pose),
so the pose leaves room to move: each step pushes the penetration depth d down along the null
space of the pose Jacobian, Δq̃ = −α·(I − J⁺J)·∇d in normalised joint units, then a DLS step
(:func:`pake.knf.refine.refine`) takes the pose back. α asks the linearised depth to reach
``-margin``. A reference is replaced only if it ends clear of the body with its pose error no
worse than before (to ``slack``); otherwise the decode stands, so clearance never trades
accuracy for clearance.

∇d is a central difference over the arm joints of the depth that
:class:`~pake.kinematics.self_collision.ArmBodyCollision` measures (the torso columns play no
part in the check: it is in the base frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pake.kinematics import PartialChain
from pake.kinematics.self_collision import ArmBodyCollision
from pake.knf.refine import ROT_LENGTH, pose_jacobian, refine, rotation_error

FD_STEP = 2e-3  # [rad] central-difference step of ∇d
MAX_STEP = 0.1  # largest null-space step, in normalised joint units (a tenth of a half range)


@dataclass(frozen=True)
class ClearanceConfig:
    # 16 steps aiming 10 mm out cleared 78 % of the in-body z = 0 decodes of 2,000 held-out
    # poses, every one of those whose source reference was clear (8 steps, 5 mm: 67 %).
    steps: int = 16  # null-space + DLS iterations
    margin: float = 0.01  # [m] how far past the surface each step aims
    slack_m: float = 1e-4  # [m] pose error a cleared reference may add (position) …
    slack_rad: float = 1e-3  # … and orientation [rad]


def _pose_error(chain: PartialChain, q: torch.Tensor, p_t: torch.Tensor, r_t: torch.Tensor):
    p, r = chain.pos_rot(q)
    return (p - p_t).norm(dim=-1), rotation_error(r, r_t).norm(dim=-1)


def _depth_gradient(check: ArmBodyCollision, q_arm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth (M,) and its central-difference gradient (M, n_arm) over the arm joints."""
    m, k = q_arm.shape
    eye = torch.eye(k, dtype=q_arm.dtype) * FD_STEP
    probes = torch.cat((q_arm, (q_arm[:, None] + eye).reshape(-1, k), (q_arm[:, None] - eye).reshape(-1, k)))
    _, depth = check.check(probes, depth=True)
    depth = depth.to(q_arm.dtype)
    d0, up, down = depth[:m], depth[m : m + m * k].reshape(m, k), depth[m + m * k :].reshape(m, k)
    return d0, (up - down) / (2 * FD_STEP)


def clear_of_body(
    chain: PartialChain,
    check: ArmBodyCollision,
    q: torch.Tensor,
    p_target: torch.Tensor,
    r_target: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    cfg: ClearanceConfig = ClearanceConfig(),
) -> torch.Tensor:
    """References (N, dof) with those whose arm is in the body moved clear where the pose allows."""
    n_torso = q.shape[1] - len(check.arm_joints)
    rows = torch.nonzero(check.check_reference(q)).squeeze(1)
    if len(rows) == 0 or cfg.steps == 0:
        return q
    qs, p_t, r_t = q[rows], p_target[rows], r_target[rows]
    pos0, ori0 = _pose_error(chain, qs, p_t, r_t)
    half = 0.5 * (high - low)
    w = torch.tensor([1.0, 1.0, 1.0, ROT_LENGTH, ROT_LENGTH, ROT_LENGTH], dtype=q.dtype)
    eye = torch.eye(q.shape[1], dtype=q.dtype)
    for _ in range(cfg.steps):
        depth, grad_arm = _depth_gradient(check, qs[:, n_torso:])
        active = depth > 0
        if not bool(active.any()):
            break
        grad = torch.zeros_like(qs)
        grad[:, n_torso:] = grad_arm
        g = grad * half  # ∂d/∂q̃ in normalised units
        _, _, jac = pose_jacobian(chain, qs)
        jn = jac * w[:, None] * half
        a = jn @ jn.transpose(-1, -2) + 1e-6 * torch.eye(6, dtype=q.dtype)
        null = eye - jn.transpose(-1, -2) @ torch.linalg.solve(a, jn)  # (I − J⁺J)
        step = -(null @ g.unsqueeze(-1)).squeeze(-1)
        slope = (g * -step).sum(-1)  # how fast d falls along the step, per unit of it
        alpha = torch.where(slope > 1e-9, (depth + cfg.margin) / slope.clamp_min(1e-9), torch.zeros_like(slope))
        dq = step * alpha[:, None]
        dq = dq * (MAX_STEP / dq.abs().amax(-1, keepdim=True).clamp_min(MAX_STEP))
        moved = refine(chain, (qs + dq * half).clamp(low, high), p_t, r_t, low, high, steps=2)
        qs = torch.where(active[:, None], moved, qs)
    pos1, ori1 = _pose_error(chain, qs, p_t, r_t)
    ok = ~check.check_reference(qs) & (pos1 <= pos0 + cfg.slack_m) & (ori1 <= ori0 + cfg.slack_rad)
    out = q.clone()
    out[rows[ok]] = qs[ok]
    return out
