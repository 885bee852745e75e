"""Frame helpers on single poses (NumPy, hot path): heading frame, roll/pitch, 6-D rotation."""

from __future__ import annotations

import math

import numpy as np


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of(r: np.ndarray) -> float:
    """Heading (yaw) of a rotation matrix: the direction of its x axis in the ground plane."""
    return math.atan2(r[1, 0], r[0, 0])


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def roll_pitch_in_heading(r_h: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) of a base orientation given in H, where R = R_y(pitch)·R_x(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -r_h[2, 0])))
    roll = math.atan2(r_h[2, 1], r_h[2, 2])
    return roll, pitch


def rot6d(r: np.ndarray) -> np.ndarray:
    """Continuous 6-D rotation representation: the first two columns (Zhou et al. 2019)."""
    return np.concatenate((r[:, 0], r[:, 1]))


def rot_rp(roll: float, pitch: float) -> np.ndarray:
    """R_y(pitch)·R_x(roll) (DESIGN.md §4)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return quat_xyzw_to_matrix(np.array([x, y, z, w]))


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> float:
    """Geodesic angle arccos((tr(R1ᵀR2) − 1)/2) [rad] (DESIGN.md §5)."""
    c = (float(np.einsum("ij,ij->", r1, r2)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))
