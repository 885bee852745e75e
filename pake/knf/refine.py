"""Batched damped-least-squares refinement of decoded references (beyond the paper; docs/knf.md).

A few Gauss–Newton steps Δq = D·J_nᵀ(J_n J_nᵀ + λ²I)⁻¹·e on the 6-D pose error e, with J the
geometric Jacobian of our FK chain (:class:`PartialChain`) and D the half-ranges
of the limits: the step is the minimum-norm one in normalised joint space, so a reference
moves as little as it must and keeps the branch of the redundancy its latent chose. Joints a
step would push past a limit are pinned there and the rest of the error is re-solved without
them, so refined references stay within limits.
"""

from __future__ import annotations

import functools

import torch
from torch.func import jvp, vmap

from pake.kinematics import PartialChain
from pake.kinematics.rotations import matrix_to_quat

ROT_LENGTH = 0.1  # m per rad: weighs orientation against position inside the damping term only


def _vee_skew(w: torch.Tensor) -> torch.Tensor:
    """Axial vector of the skew part of (…, 3, 3) matrices."""
    return 0.5 * torch.stack(
        (w[..., 2, 1] - w[..., 1, 2], w[..., 0, 2] - w[..., 2, 0], w[..., 1, 0] - w[..., 0, 1]), -1
    )


def _axis_angle_matrix(k: torch.Tensor, kk: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues: the axis's cross-product matrix K and K², (N,) angles → (N, 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    eye = torch.eye(3, dtype=angle.dtype)
    return eye + s[:, None, None] * k + (1.0 - c)[:, None, None] * kk


Constants = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


@functools.lru_cache(maxsize=32)
def _chain_constants(chain: PartialChain, dtype: torch.dtype) -> tuple[list[Constants], torch.Tensor, torch.Tensor]:
    """Per joint (origin xyz, origin rotation, axis, K, K²), then the tool's xyz and rotation, as
    tensors of ``dtype``: built once per chain, not on every call (most of the cost at small batches)."""
    with torch.inference_mode(False):  # cached tensors must serve calls outside inference mode too
        return _build_constants(chain, dtype)


def _build_constants(chain: PartialChain, dtype: torch.dtype) -> tuple[list[Constants], torch.Tensor, torch.Tensor]:
    joints = []
    for j in chain.joints:
        axis = torch.tensor(j.axis, dtype=dtype)
        x, y, z = axis
        k = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=dtype)
        joints.append(
            (torch.tensor(j.origin_xyz, dtype=dtype), torch.tensor(j.origin_rot, dtype=dtype), axis, k, k @ k)
        )
    return joints, torch.tensor(chain.tool_xyz, dtype=dtype), torch.tensor(chain.tool_rot, dtype=dtype)


def pose_jacobian(chain: PartialChain, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """EE position (N, 3), rotation (N, 3, 3) and geometric Jacobian (N, 6, dof) [linear; angular in H].

    The chain's joints are walked once, keeping every joint's axis a and origin o in H: a
    revolute column is (a × (p − o), a), a prismatic one (a, 0). Same chain description as
    :class:`PartialChain`; :func:`pose_jacobian_autodiff` (forward-mode AD through its FK) is
    the reference the tests hold it to. About 5× cheaper than the autodiff one at batch 64.
    """
    n, dtype = q.shape[0], q.dtype
    rot = torch.eye(3, dtype=dtype).expand(n, 3, 3)
    pos = torch.zeros((n, 3), dtype=dtype)
    axes, origins, prismatic, cols = [], [], [], []
    constants, tool_xyz, tool_rot = _chain_constants(chain, dtype)
    for j, (xyz, r0, axis, k, kk) in zip(chain.joints, constants):
        pos = pos + rot @ xyz
        rot = rot @ r0
        a = rot @ axis
        axes.append(a)
        origins.append(pos)
        prismatic.append(j.kind == "prismatic")
        cols.append(j.q_index)
        qi = q[:, j.q_index]
        if j.kind == "prismatic":
            pos = pos + a * qi[:, None]
        else:
            rot = rot @ _axis_angle_matrix(k, kk, qi)
    pos = pos + rot @ tool_xyz
    rot = rot @ tool_rot
    jac = torch.zeros((n, 6, q.shape[1]), dtype=dtype)
    for a, o, pri, col in zip(axes, origins, prismatic, cols):
        if pri:
            jac[:, :3, col] = a
        else:
            jac[:, :3, col] = torch.cross(a, pos - o, dim=-1)
            jac[:, 3:, col] = a
    return pos, rot, jac


def pose_jacobian_autodiff(chain: PartialChain, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`pose_jacobian` by forward-mode autodiff through :meth:`PartialChain.pos_rot`."""
    p, r = chain.pos_rot(q)
    eye = torch.eye(q.shape[1], dtype=q.dtype).unsqueeze(1).expand(-1, q.shape[0], -1)
    dp, dr = vmap(lambda t: jvp(chain.pos_rot, (q,), (t,))[1])(eye)  # (dof, N, 3), (dof, N, 3, 3)
    omega = _vee_skew(dr @ r.transpose(-1, -2).unsqueeze(0))  # dR·Rᵀ = [ω]× for each joint column
    jac = torch.cat((dp, omega), dim=-1).permute(1, 2, 0)
    return p, r, jac


def rotation_error(r: torch.Tensor, r_target: torch.Tensor) -> torch.Tensor:
    """Rotation vector of R*·Rᵀ (N, 3): the rotation in H that takes R to R*."""
    quat = matrix_to_quat(r_target @ r.transpose(-1, -2))  # w ≥ 0: the short way round
    w, v = quat[:, :1], quat[:, 1:]
    n = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(n, w)
    return v * torch.where(n > 1e-12, angle / n.clamp_min(1e-12), torch.full_like(n, 2.0))


def _solve(jac: torch.Tensor, err: torch.Tensor, damping: torch.Tensor) -> torch.Tensor:
    a = jac @ jac.transpose(-1, -2)
    a = a + (damping**2)[:, None, None] * torch.eye(a.shape[-1], dtype=a.dtype)
    return (jac.transpose(-1, -2) @ torch.linalg.solve(a, err.unsqueeze(-1))).squeeze(-1)


def refine(
    chain: PartialChain,
    q: torch.Tensor,
    p_target: torch.Tensor,
    r_target: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    steps: int,
    damping: float = 1e-3,
) -> torch.Tensor:
    """``steps`` DLS steps from q (N, dof) towards target positions (N, 3) and rotations (N, 3, 3).

    A step that does not lower a reference's (weighted) pose error is rejected and that
    reference's damping raised ×10 (Levenberg–Marquardt), so refinement never makes a reference
    worse, even from far-off decodes where the linearisation fails. The inputs' dtype is kept
    (float64 gives sub-µm results; float32 stops at ≈ 1e-6 m).
    """
    half = 0.5 * (high - low)
    w = torch.tensor([1.0, 1.0, 1.0, ROT_LENGTH, ROT_LENGTH, ROT_LENGTH], dtype=q.dtype)

    def linearise(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p, r, jac = pose_jacobian(chain, q)
        err = torch.cat((p_target - p, rotation_error(r, r_target)), dim=-1) * w
        return err, jac * w[:, None] * half  # rows weighted, columns in normalised joint units

    err, jn = linearise(q)
    damp = torch.full((q.shape[0],), damping, dtype=q.dtype)
    for _ in range(steps):
        dq = _solve(jn, err, damp) * half
        new = q + dq
        over = (new < low) | (new > high)
        if bool(over.any()):
            pinned = torch.where(over, new.clamp(low, high) - q, torch.zeros_like(q))
            rest = err - (jn @ (pinned / half).unsqueeze(-1)).squeeze(-1)
            free = _solve(jn * (~over).unsqueeze(1), rest, damp) * half
            new = q + pinned + torch.where(over, torch.zeros_like(q), free)
        new = new.clamp(low, high)
        err_new, jn_new = linearise(new)
        better = err_new.norm(dim=-1) < err.norm(dim=-1)
        q = torch.where(better[:, None], new, q)
        err = torch.where(better[:, None], err_new, err)
        jn = torch.where(better[:, None, None], jn_new, jn)
        damp = torch.where(better, (damp * 0.1).clamp_min(damping), damp * 10.0)
    return q
