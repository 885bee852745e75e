"""The quantities of one control step, computed once and shared by every MDP term.

Everything is expressed in the heading frame H (docs/design.md) unless the name says otherwise
(``_b``: base frame, ``_w``: world). A context holds one env's step or a batch of envs' steps
(a leading env dimension on every array): the LLC env computes its terms for all of a worker's
envs at once, because per-env NumPy calls on 3-vectors cost more than the physics they describe.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pake.mdp.commands import Commands
from pake.mdp.frames import roll_pitch_in_heading, rot_z, yaw_of
from pake.sim.world import RobotState


class FeetTimers:
    """Air and stance durations per foot, and the air time of a swing that just ended; arrays of
    shape ``batch + (n_feet,)``."""

    def __init__(self, n_feet: int, batch: tuple[int, ...] = ()):
        shape = (*batch, n_feet)
        self.air = np.zeros(shape)
        self.stance = np.zeros(shape)
        self.last_air = np.zeros(shape)
        self.touchdown = np.zeros(shape, dtype=bool)
        self.contact = np.ones(shape, dtype=bool)

    def reset(self, contact: np.ndarray, j: int | slice = slice(None)) -> None:
        """Zero the timers of env ``j`` (all envs by default), its feet in ``contact``."""
        self.air[j] = 0.0
        self.stance[j] = 0.0
        self.last_air[j] = 0.0
        self.touchdown[j] = False
        self.contact[j] = contact

    def update(self, contact: np.ndarray, dt: float) -> None:
        self.touchdown = contact & ~self.contact
        self.last_air = np.where(self.touchdown, self.air, 0.0)
        self.air = np.where(contact, 0.0, self.air + dt)
        self.stance = np.where(contact, self.stance + dt, 0.0)
        self.contact = contact.copy()

    def row(self, j: int) -> FeetTimers:
        """The timers of env ``j`` of a batch (views)."""
        out = FeetTimers.__new__(FeetTimers)
        for k in ("air", "stance", "last_air", "touchdown", "contact"):
            setattr(out, k, getattr(self, k)[j])
        return out


@dataclass
class StepContext:
    state: RobotState
    cmd: Commands
    dt: float
    lambda_c: float  # curriculum factor λ_c (paper Sec. III-C.2/4)
    actions: np.ndarray  # (3, n_act): a_{t-1}, a_{t-2}, a_{t-3} — newest first
    qd_prev: np.ndarray  # joint velocities one control step earlier
    q_nominal: np.ndarray  # (n_joints,) nominal legs + the episode's arm nominal
    feet: FeetTimers
    # derived
    r_base_w: np.ndarray
    yaw: float | np.ndarray
    r_base_h: np.ndarray
    torso: np.ndarray  # (3,) height, roll, pitch — what c_base commands
    height: float | np.ndarray  # views into ``torso``
    roll: float | np.ndarray
    pitch: float | np.ndarray
    lin_vel_h: np.ndarray
    ang_vel_h: np.ndarray
    ang_vel_b: np.ndarray
    lin_vel_b: np.ndarray
    gravity_b: np.ndarray
    ee_pos_h: np.ndarray
    ee_rot_h: np.ndarray
    foot_pos_h: np.ndarray  # (n_feet, 3), z = height above ground
    foot_vel_h: np.ndarray  # (n_feet, 3)

    @property
    def q_accel(self) -> np.ndarray:
        return (self.state.qd - self.qd_prev) / self.dt

    def row(self, j: int) -> StepContext:
        """Env ``j``'s step of a batched context (views; for plots, metrics and overlays)."""

        def pick(v):
            if hasattr(v, "row"):
                return v.row(j)
            return v[j] if isinstance(v, np.ndarray) else v

        return StepContext(**{f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)})


def _t(r: np.ndarray) -> np.ndarray:
    """Transpose of (..., 3, 3) rotations."""
    return np.swapaxes(r, -1, -2)


def build_context(
    state: RobotState,
    cmd: Commands,
    *,
    dt: float,
    lambda_c: float,
    actions: np.ndarray,
    qd_prev: np.ndarray,
    q_nominal: np.ndarray,
    feet: FeetTimers,
) -> StepContext:
    r_w = state.base_rot
    yaw = yaw_of(r_w)
    r_yaw = rot_z(yaw)
    r_yaw_t = _t(r_yaw)
    r_h = r_yaw_t @ r_w
    roll, pitch = roll_pitch_in_heading(r_h)
    torso = np.stack((state.base_pos[..., 2], roll, pitch), axis=-1)
    origin = state.base_pos.copy()
    origin[..., 2] = 0.0
    # Rows v_iᵀ R = (Rᵀ v_i)ᵀ: each frame change is one matrix product for all of its vectors.
    in_h = np.stack((state.base_lin_vel, state.base_ang_vel, state.ee_pos - origin), axis=-2) @ r_yaw
    in_b = in_h[..., :2, :] @ r_h  # R_wᵀ v = R_hᵀ R_yawᵀ v
    return StepContext(
        state=state,
        cmd=cmd,
        dt=dt,
        lambda_c=lambda_c,
        actions=actions,
        qd_prev=qd_prev,
        q_nominal=q_nominal,
        feet=feet,
        r_base_w=r_w,
        yaw=yaw,
        r_base_h=r_h,
        torso=torso,
        height=torso[..., 0],
        roll=torso[..., 1],
        pitch=torso[..., 2],
        lin_vel_h=in_h[..., 0, :],
        ang_vel_h=in_h[..., 1, :],
        ang_vel_b=in_b[..., 1, :],
        lin_vel_b=in_b[..., 0, :],
        gravity_b=-r_w[..., 2, :],  # R_wᵀ (0, 0, −1)
        ee_pos_h=in_h[..., 2, :],
        ee_rot_h=r_yaw_t @ state.ee_rot,
        foot_pos_h=(state.foot_pos - origin[..., None, :]) @ r_yaw,
        foot_vel_h=state.foot_vel @ r_yaw,
    )
