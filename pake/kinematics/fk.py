"""Batched forward kinematics from a partial reference to the EE pose in the heading frame H.

The partial reference (docs/design.md) fixes the base in H: T_H←base = Trans(0, 0, h)·R_y(pitch)·R_x(roll).
We treat those three as virtual joints (prismatic z, revolute y, revolute x) in front of the URDF
chain base → EE, so the whole map is one serial chain of 1-DoF joints.

Why not a generic 4×4 matmul per joint (what pytorch-kinematics does)? The chain is fixed and
most joint axes and origins are axis-aligned, so the rotation is kept as nine separate (N,) tensors
and every multiplication by a constant 0 or ±1 is folded away when the chain is compiled. What is
left is ~100 fused-multiply-adds per sample, which is what makes a 170 M-pair dataset a
seconds-scale job (paper Sec. III-B.1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np
import torch

from pake.kinematics.rotations import quat_from_entries
from pake.robot.spec import TORSO_REF_NAMES, RobotSpec

Entry = Union[float, torch.Tensor]  # a constant (folded at trace time) or an (N,) tensor
Mat = list[list[Entry]]


def _mul(a: Entry, b: Entry) -> Entry:
    if isinstance(a, float):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0 and not isinstance(b, float):
            return -b
    if isinstance(b, float):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0 and not isinstance(a, float):
            return -a
    return a * b


def _add(a: Entry, b: Entry) -> Entry:
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _dot(row: list[Entry], col: list[Entry]) -> Entry:
    out: Entry = 0.0
    for a, b in zip(row, col):
        out = _add(out, _mul(a, b))
    return out


def _matmul(a: Mat, b: Mat) -> Mat:
    return [[_dot(a[i], [b[k][j] for k in range(3)]) for j in range(3)] for i in range(3)]


def _matvec(a: Mat, v: list[Entry]) -> list[Entry]:
    return [_dot(a[i], v) for i in range(3)]


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF origin rotation: R = R_z(yaw)·R_y(pitch)·R_x(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _const(m: np.ndarray) -> Mat:
    """Constant matrix with round-off snapped so exact zeros / ones fold away."""
    out = np.where(np.abs(m) < 1e-12, 0.0, m)
    out = np.where(np.abs(np.abs(out) - 1.0) < 1e-12, np.sign(out), out)
    return [[float(x) for x in row] for row in out]


def _const_rows(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """:func:`_const` as the nested tuples a (frozen) compiled chain stores."""
    return tuple(tuple(float(x) for x in row) for row in _const(m))


def _vec3(v: np.ndarray) -> tuple[float, float, float]:
    x, y, z = v.tolist()
    return x, y, z


def _axis_rotation(axis: np.ndarray, c: torch.Tensor, s: torch.Tensor) -> Mat:
    """Rotation by an angle with cosine c and sine s about a unit axis (Rodrigues)."""
    x, y, z = (float(v) for v in axis)
    one_c = 1.0 - c
    return [
        [_add(c, _mul(x * x, one_c)), _add(_mul(x * y, one_c), _mul(-z, s)), _add(_mul(x * z, one_c), _mul(y, s))],
        [_add(_mul(x * y, one_c), _mul(z, s)), _add(c, _mul(y * y, one_c)), _add(_mul(y * z, one_c), _mul(-x, s))],
        [_add(_mul(x * z, one_c), _mul(-y, s)), _add(_mul(y * z, one_c), _mul(x, s)), _add(c, _mul(z * z, one_c))],
    ]


def _aligned_rotation(axis: np.ndarray, c: torch.Tensor, s: torch.Tensor) -> Mat | None:
    """Sparse rotation for an axis of ±e_k (the usual case), or None for a general axis."""
    k = int(np.argmax(np.abs(axis)))
    if abs(abs(axis[k]) - 1.0) > 1e-12:
        return None
    sign = float(np.sign(axis[k]))
    s = s if sign > 0 else -s
    i, j = (k + 1) % 3, (k + 2) % 3
    m: Mat = [[0.0] * 3 for _ in range(3)]
    m[k][k] = 1.0
    m[i][i], m[j][j], m[i][j], m[j][i] = c, c, -s, s
    return m


def _tensor(e: Entry, like: torch.Tensor) -> torch.Tensor:
    """A folded constant becomes a full (N,) column again at the chain's output."""
    if isinstance(e, torch.Tensor):
        return e
    return torch.full((like.shape[0],), e, dtype=like.dtype, device=like.device)


@dataclass(frozen=True)
class ChainJoint:
    """One step of the compiled chain: a constant origin transform, then a 1-DoF motion."""

    name: str
    kind: str  # "revolute" | "prismatic"
    origin_xyz: tuple[float, float, float]
    origin_rot: tuple[tuple[float, ...], ...]  # 3×3, identity for most joints
    axis: tuple[float, float, float]
    q_index: int  # column of the partial reference that drives it


@dataclass(frozen=True)
class PartialChain:
    """The partial reference → EE chain of a robot spec, compiled for fast batched FK."""

    joints: tuple[ChainJoint, ...]
    tool_xyz: tuple[float, float, float]  # trailing fixed transform to the EE frame
    tool_rot: tuple[tuple[float, ...], ...]
    dof: int

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> PartialChain:
        index = {name: i for i, name in enumerate(spec.ref_names)}
        eye = tuple(tuple(float(v) for v in row) for row in np.eye(3))
        zero = (0.0, 0.0, 0.0)
        # Virtual base joints in composition order: height, then pitch, then roll (docs/design.md).
        virtual = [
            ChainJoint("height", "prismatic", zero, eye, (0.0, 0.0, 1.0), index["height"]),
            ChainJoint("pitch", "revolute", zero, eye, (0.0, 1.0, 0.0), index["pitch"]),
            ChainJoint("roll", "revolute", zero, eye, (1.0, 0.0, 0.0), index["roll"]),
        ]
        assert set(TORSO_REF_NAMES) == {j.name for j in virtual}
        joints = list(virtual)
        # Accumulate fixed-joint transforms and fold them into the next movable joint's origin.
        acc_r, acc_p = np.eye(3), np.zeros(3)
        for j in spec.arm_chain:
            r = acc_r @ rpy_matrix(np.asarray(j.rpy))
            p = acc_p + acc_r @ np.asarray(j.xyz)
            if not j.movable:
                acc_r, acc_p = r, p
                continue
            kind = "prismatic" if j.type == "prismatic" else "revolute"
            joints.append(ChainJoint(j.name, kind, _vec3(p), _const_rows(r), j.axis, index[j.name]))
            acc_r, acc_p = np.eye(3), np.zeros(3)
        return cls(tuple(joints), _vec3(acc_p), _const_rows(acc_r), spec.ref_dim)

    def forward(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[list[torch.Tensor]]]:
        """EE position entries [x, y, z] and rotation entries R[i][j], each an (N,) tensor."""
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"partial reference must be (N, {self.dof}), got {tuple(q.shape)}")
        rot: Mat = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        pos: list[Entry] = [0.0, 0.0, 0.0]
        for j in self.joints:
            pos = [_add(a, b) for a, b in zip(pos, _matvec(rot, list(j.origin_xyz)))]
            if any(j.origin_rot[i][k] != float(i == k) for i in range(3) for k in range(3)):
                rot = _matmul(rot, [list(r) for r in j.origin_rot])
            qi = q[:, j.q_index]
            axis = np.asarray(j.axis)
            if j.kind == "prismatic":
                pos = [_add(a, b) for a, b in zip(pos, _matvec(rot, [_mul(float(v), qi) for v in axis]))]
                continue
            c, s = torch.cos(qi), torch.sin(qi)
            motion = _aligned_rotation(axis, c, s) or _axis_rotation(axis, c, s)
            rot = _matmul(rot, motion)
        pos = [_add(a, b) for a, b in zip(pos, _matvec(rot, list(self.tool_xyz)))]
        rot = _matmul(rot, [list(r) for r in self.tool_rot])
        return [_tensor(e, q) for e in pos], [[_tensor(e, q) for e in row] for row in rot]

    def pose(self, q: torch.Tensor) -> torch.Tensor:
        """(N, 9) partial references → (N, 7) EE poses in H: (x, y, z, qw, qx, qy, qz), w ≥ 0."""
        pos, rot = self.forward(q)
        quat = quat_from_entries(*(e for row in rot for e in row))
        return torch.cat((torch.stack(pos, dim=-1), quat), dim=-1)

    def pos_rot(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 9) → EE position (N, 3) and rotation matrix (N, 3, 3) in H."""
        pos, rot = self.forward(q)
        return torch.stack(pos, dim=-1), torch.stack([torch.stack(r, dim=-1) for r in rot], dim=-2)
