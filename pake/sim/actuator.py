"""The actuator model: an explicit PD torque within the joint's effort and velocity ratings.

The torque–speed envelope is the rated box: up to the effort rating τ_max at any speed below the
velocity rating ω_max, and nothing that would drive the joint past ω_max. It is applied through
Bullet's velocity motor: the motor is asked for ω_max in the direction of the torque with at most
|τ| of force, so the constraint solver gives exactly τ while the joint is slower than its rating
and only what holds it at ω_max once it gets there. That makes the speed limit implicit: solved
together with contacts and joint limits, with no overshoot.

Why not the linear DC-motor line of Isaac Lab's ``DCMotor`` (τ ≤ τ_max·(1 − ω/ω_max))? Applied
explicitly at the 500 Hz physics rate, its slope acts as a damper of τ_max/ω_max, and explicit
damping is stable only while kd·dt/I < 2: on the Z1's wrist (30 N·m / 3.14 rad/s on
I ≈ 8e-4 kg·m²) that is ≈ 25, and the wrist chattered past its rating. The ratings are Unitree's
URDF values (docs/robot.md).
"""

from __future__ import annotations

import numpy as np


def motor_command(tau: float, velocity: float) -> tuple[float, float]:
    """(target velocity, maximum force) of the velocity motor that applies ``tau`` without
    driving the joint past ``velocity`` (its rating): one joint, floats, the physics loop's form."""
    return (velocity if tau >= 0.0 else -velocity), abs(tau)


def clip_effort(tau: np.ndarray, effort: np.ndarray) -> np.ndarray:
    """Torques clipped to ± the effort ratings (arrays)."""
    return np.clip(tau, -np.asarray(effort), np.asarray(effort))
