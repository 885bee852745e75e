"""Rotation helpers shared by FK, metrics and tests. Quaternions are (w, x, y, z), w ≥ 0.

All functions are batched over leading dimensions and work on torch tensors of any float dtype.
"""

from __future__ import annotations

import torch


def canonical_quat(q: torch.Tensor) -> torch.Tensor:
    """Flip each quaternion to the hemisphere w ≥ 0 (q and −q are the same rotation)."""
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_quat(r: torch.Tensor) -> torch.Tensor:
    """(…, 3, 3) rotation matrices → (…, 4) canonical quaternions.

    Shepperd's method: the largest of |w|, |x|, |y|, |z| is taken from the diagonal and the others
    from off-diagonal sums, so precision holds near every rotation (no sqrt of a tiny number).
    """
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    return quat_from_entries(r00, r01, r02, r10, r11, r12, r20, r21, r22)


def quat_from_entries(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> torch.Tensor:
    """:func:`matrix_to_quat` on the nine entries given as separate (…) tensors (FK's layout)."""
    tw = 1.0 + r00 + r11 + r22
    tx = 1.0 + r00 - r11 - r22
    ty = 1.0 - r00 + r11 - r22
    tz = 1.0 - r00 - r11 + r22
    # Candidate k uses 4·q_k² = t_k; the others follow from the off-diagonal sums / differences.
    cands = (
        (tw, r21 - r12, r02 - r20, r10 - r01),
        (r21 - r12, tx, r01 + r10, r02 + r20),
        (r02 - r20, r01 + r10, ty, r12 + r21),
        (r10 - r01, r02 + r20, r12 + r21, tz),
    )
    # Select the candidate with the largest t_k (branch-free, elementwise).
    use_w = (tw >= tx) & (tw >= ty) & (tw >= tz)
    use_x = ~use_w & (tx >= ty) & (tx >= tz)
    use_y = ~use_w & ~use_x & (ty >= tz)
    comps = [
        torch.where(use_w, cw, torch.where(use_x, cx, torch.where(use_y, cy, cz))) for cw, cx, cy, cz in zip(*cands)
    ]
    tb = torch.where(use_w, tw, torch.where(use_x, tx, torch.where(use_y, ty, tz)))
    q = torch.stack(comps, dim=-1) * (0.5 * torch.rsqrt(tb.clamp_min(1e-30))).unsqueeze(-1)
    return canonical_quat(q)


def quat_to_matrix(q: torch.Tensor, normalise: bool = True) -> torch.Tensor:
    """(…, 4) quaternions (w, x, y, z), not necessarily unit → (…, 3, 3) rotation matrices;
    ``normalise=False`` takes them as unit, as NumPy's ``quat_wxyz_to_matrix`` does."""
    if normalise:
        q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def quat_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Geodesic angle [rad] between two rotations given as unit quaternions (docs/design.md).

    2·atan2(‖vec(q1* q2)‖, |w(q1* q2)|) equals arccos((tr(R1ᵀR2) − 1)/2) and stays precise for
    tiny angles, where arccos loses half the digits.
    """
    w1, v1 = q1[..., :1], q1[..., 1:]
    w2, v2 = q2[..., :1], q2[..., 1:]
    w = (w1 * w2 + (v1 * v2).sum(-1, keepdim=True)).squeeze(-1)
    v = w1 * v2 - w2 * v1 - torch.cross(v1, v2, dim=-1)
    return 2.0 * torch.atan2(v.norm(dim=-1), w.abs())


def rotation_angle(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """Geodesic angle [rad] between rotation matrices (…, 3, 3)."""
    return quat_angle(matrix_to_quat(r1), matrix_to_quat(r2))


def euler_rp_to_matrix(roll: torch.Tensor, pitch: torch.Tensor) -> torch.Tensor:
    """R_y(pitch)·R_x(roll): the base orientation in H for a partial reference (docs/design.md)."""
    cr, sr, cp, sp = torch.cos(roll), torch.sin(roll), torch.cos(pitch), torch.sin(pitch)
    zero = torch.zeros_like(roll)
    rows = ((cp, sp * sr, sp * cr), (zero, cr, -sr), (-sp, cp * sr, cp * cr))
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)
