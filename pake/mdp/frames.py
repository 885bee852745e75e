"""Frame helpers (NumPy, hot path): heading frame, roll/pitch, 6-D rotation.

``yaw_of``, ``rot_z``, ``roll_pitch_in_heading`` and ``rot6d`` take one pose or a batch (leading
dimensions), so the LLC's MDP terms run on all of a worker's envs at once."""

from __future__ import annotations

import math

import numpy as np


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in x, y, z, w order."""
    q = np.asarray(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return r.reshape(*q.shape[:-1], 3, 3)


def yaw_of(r: np.ndarray) -> np.ndarray:
    """Heading (yaw) of rotation matrices (..., 3, 3): the direction of the x axis in the ground plane."""
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def rot_z(yaw: float | np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) about z by ``yaw`` (a float or an array of them)."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros(np.shape(yaw) + (3, 3))
    r[..., 0, 0] = c
    r[..., 0, 1] = -s
    r[..., 1, 0] = s
    r[..., 1, 1] = c
    r[..., 2, 2] = 1.0
    return r


def roll_pitch_in_heading(r_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) of base orientations (..., 3, 3) given in H, where R = R_y(pitch)·R_x(roll)."""
    pitch = np.arcsin(np.clip(-r_h[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(r_h[..., 2, 1], r_h[..., 2, 2])
    return roll, pitch


def rot6d(r: np.ndarray) -> np.ndarray:
    """Continuous 6-D rotation representation of (..., 3, 3): the first two columns (Zhou et al. 2019)."""
    return np.concatenate((r[..., :, 0], r[..., :, 1]), axis=-1)


def rot_rp(roll: float, pitch: float) -> np.ndarray:
    """R_y(pitch)·R_x(roll) (docs/design.md)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in w, x, y, z order."""
    return quat_xyzw_to_matrix(np.roll(np.asarray(q), -1, axis=-1))


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> float:
    """Geodesic angle arccos((tr(R1ᵀR2) − 1)/2) [rad] (docs/design.md)."""
    c = (float(np.einsum("ij,ij->", r1, r2)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))
