"""The quantities of one control step, computed once and shared by every MDP term.

Everything is expressed in the heading frame H (DESIGN.md §4) unless the name says otherwise
(``_b``: base frame, ``_w``: world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pake.mdp.commands import Commands
from pake.mdp.frames import quat_xyzw_to_matrix, roll_pitch_in_heading, rot_z, yaw_of
from pake.sim.world import RobotState

GRAVITY_W = np.array([0.0, 0.0, -1.0])


class FeetTimers:
    """Air and stance durations per foot, and the air time of a swing that just ended."""

    def __init__(self, n_feet: int):
        self.air = np.zeros(n_feet)
        self.stance = np.zeros(n_feet)
        self.last_air = np.zeros(n_feet)
        self.touchdown = np.zeros(n_feet, dtype=bool)
        self.contact = np.ones(n_feet, dtype=bool)

    def reset(self, contact: np.ndarray) -> None:
        self.air[:] = 0.0
        self.stance[:] = 0.0
        self.last_air[:] = 0.0
        self.touchdown[:] = False
        self.contact = contact.copy()

    def update(self, contact: np.ndarray, dt: float) -> None:
        self.touchdown = contact & ~self.contact
        self.last_air = np.where(self.touchdown, self.air, 0.0)
        self.air = np.where(contact, 0.0, self.air + dt)
        self.stance = np.where(contact, self.stance + dt, 0.0)
        self.contact = contact.copy()


@dataclass
class StepContext:
    state: RobotState
    cmd: Commands
    dt: float
    lam: float  # curriculum factor λ_c
    actions: np.ndarray  # (3, n_act): a_{t-1}, a_{t-2}, a_{t-3} — newest first
    qd_prev: np.ndarray  # joint velocities one control step earlier
    q_nominal: np.ndarray  # (18,) nominal legs + the episode's arm nominal
    feet: FeetTimers
    # derived
    r_base_w: np.ndarray
    yaw: float
    r_base_h: np.ndarray
    height: float
    roll: float
    pitch: float
    lin_vel_h: np.ndarray
    ang_vel_h: np.ndarray
    ang_vel_b: np.ndarray
    lin_vel_b: np.ndarray
    gravity_b: np.ndarray
    ee_pos_h: np.ndarray
    ee_rot_h: np.ndarray
    foot_pos_h: np.ndarray  # (4, 3), z = height above ground
    foot_vel_h: np.ndarray  # (4, 3)

    @property
    def q_accel(self) -> np.ndarray:
        return (self.state.qd - self.qd_prev) / self.dt


def build_context(
    state: RobotState,
    cmd: Commands,
    *,
    dt: float,
    lam: float,
    actions: np.ndarray,
    qd_prev: np.ndarray,
    q_nominal: np.ndarray,
    feet: FeetTimers,
) -> StepContext:
    r_w = quat_xyzw_to_matrix(state.base_quat)
    yaw = yaw_of(r_w)
    r_yaw = rot_z(yaw)
    r_h = r_yaw.T @ r_w
    roll, pitch = roll_pitch_in_heading(r_h)
    origin = np.array([state.base_pos[0], state.base_pos[1], 0.0])
    return StepContext(
        state=state,
        cmd=cmd,
        dt=dt,
        lam=lam,
        actions=actions,
        qd_prev=qd_prev,
        q_nominal=q_nominal,
        feet=feet,
        r_base_w=r_w,
        yaw=yaw,
        r_base_h=r_h,
        height=float(state.base_pos[2]),
        roll=roll,
        pitch=pitch,
        lin_vel_h=r_yaw.T @ state.base_lin_vel,
        ang_vel_h=r_yaw.T @ state.base_ang_vel,
        ang_vel_b=r_w.T @ state.base_ang_vel,
        lin_vel_b=r_w.T @ state.base_lin_vel,
        gravity_b=r_w.T @ GRAVITY_W,
        ee_pos_h=r_yaw.T @ (state.ee_pos - origin),
        ee_rot_h=r_yaw.T @ quat_xyzw_to_matrix(state.ee_quat),
        foot_pos_h=(state.foot_pos - origin) @ r_yaw,
        foot_vel_h=state.foot_vel @ r_yaw,
    )
