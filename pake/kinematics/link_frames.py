"""Frames of a robot's links in its base-link frame: batched over joint angles, or at fixed ones.

The batched form is the constant-folding FK of :mod:`pake.kinematics.fk` (a rotation is nine
(N,) entries, products with constant 0 / ±1 folded when the chain is compiled) for every link
of a list instead of only the EE: on a CPU a batched 3×3 matmul (``torch.bmm``) costs about ten
times as much. Fixed joints are folded into the next movable one, so there is one frame per
movable joint, and a link is a constant transform in the frame of the last one above it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pake.errors import PakeError
from pake.kinematics.fk import (
    Entry,
    Mat,
    _add,
    _aligned_rotation,
    _axis_rotation,
    _const,
    _matmul,
    _matvec,
    _mul,
    rpy_matrix,
)
from pake.robot.urdf import Urdf, UrdfJoint

Vec = list[Entry]
Frame = tuple[Mat, Vec]  # rotation entries R[i][j] and origin [x, y, z], base-link frame


def _floats(v: np.ndarray) -> Vec:
    return [float(x) for x in v]


def transform(rpy: Sequence[float], xyz: Sequence[float]) -> np.ndarray:
    """4×4 homogeneous transform of a URDF ``<origin rpy xyz>``."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rpy_matrix(np.asarray(rpy, dtype=np.float64)), np.asarray(xyz, dtype=np.float64)
    return t


def joint_motion(joint: UrdfJoint, q: float) -> np.ndarray:
    """4×4 transform of a movable joint at position ``q`` (rotation or shift along its axis)."""
    t, axis = np.eye(4), np.asarray(joint.axis, dtype=np.float64)
    if joint.type == "prismatic":
        t[:3, 3] = q * axis
        return t
    k = np.cross(np.eye(3), axis)  # K v = axis × v (row i is e_i × axis)
    t[:3, :3] = np.eye(3) + np.sin(q) * k + (1.0 - np.cos(q)) * (k @ k)
    return t


def link_pose(urdf: Urdf, base: str, link: str, angles: Mapping[str, float], what: str) -> np.ndarray:
    """Base → link transform with every movable joint on the way at ``angles[joint]``;
    ``what`` names the joint set in the error for a joint that ``angles`` lacks."""
    t = np.eye(4)
    for j in urdf.path_between(base, link):
        t = t @ transform(j.rpy, j.xyz)
        if j.movable:
            if j.name not in angles:
                raise PakeError(f"{urdf.path}: link {link!r} moves with joint {j.name!r}, which is not one of {what}")
            t = t @ joint_motion(j, angles[j.name])
    return t


@dataclass(frozen=True)
class _Step:
    """A movable joint: a constant origin in its parent's frame (fixed joints folded in), then its motion."""

    parent: int  # frame index; 0 is the base link
    rot: Mat
    xyz: Vec
    axis: np.ndarray
    column: int  # column of q that drives it
    prismatic: bool


class LinkFrames:
    """Batched base-frame poses of ``links``, driven by the joints ``joints`` (columns of q, in order)."""

    def __init__(self, urdf: Urdf, base: str, links: Sequence[str], joints: Sequence[str], what: str):
        column = {name: i for i, name in enumerate(joints)}
        self.dof = len(joints)
        self.frame: dict[str, int] = {}  # link -> index of its frame
        self.offset: dict[str, np.ndarray] = {}  # link -> its 4×4 pose in that frame
        steps: list[_Step] = []
        of_joint: dict[str, int] = {}
        for link in links:
            f, acc = 0, np.eye(4)
            for j in urdf.path_between(base, link):
                acc = acc @ transform(j.rpy, j.xyz)
                if not j.movable:
                    continue
                if j.name not in column:
                    raise PakeError(
                        f"{urdf.path}: link {link!r} moves with joint {j.name!r}, which is not one of {what}"
                    )
                if j.name not in of_joint:
                    rot, xyz = _const(acc[:3, :3]), _floats(acc[:3, 3])
                    axis = np.asarray(j.axis, dtype=np.float64)
                    steps.append(_Step(f, rot, xyz, axis, column[j.name], j.type == "prismatic"))
                    of_joint[j.name] = len(steps)
                f, acc = of_joint[j.name], np.eye(4)
            self.frame[link], self.offset[link] = f, acc
        self._steps = tuple(steps)
        self.n_frames = len(steps) + 1

    def forward(self, q: torch.Tensor) -> list[Frame]:
        """Every frame (index 0 = the base link) for joint angles ``q`` (N, dof)."""
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"joint angles must be (N, {self.dof}), got {tuple(q.shape)}")
        eye: Mat = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        frames: list[Frame] = [(eye, [0.0, 0.0, 0.0])]
        qt = q.t().contiguous()  # one contiguous row per joint: cos / sin on strided columns cost ~30 % more
        cos, sin = torch.cos(qt), torch.sin(qt)
        for st in self._steps:
            rot, pos = frames[st.parent]
            pos = [_add(a, b) for a, b in zip(pos, _matvec(rot, st.xyz))]
            if st.rot != eye:
                rot = _matmul(rot, st.rot)
            if st.prismatic:
                qi = qt[st.column]
                pos = [_add(a, b) for a, b in zip(pos, _matvec(rot, [_mul(float(v), qi) for v in st.axis]))]
            else:
                c, s = cos[st.column], sin[st.column]
                rot = _matmul(rot, _aligned_rotation(st.axis, c, s) or _axis_rotation(st.axis, c, s))
            frames.append((rot, pos))
        return frames
