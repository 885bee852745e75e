"""LLC reward terms (paper Sec. III-C.4, Table "Compact reward terms").

Each term is a plain function of the step context, paired with a scale from
:class:`RewardConfig` (0 disables it) and a group: task terms sum to r_pos, penalties (given as
positive magnitudes) to r_neg = −Σ scale·term, and r = r_pos · exp(0.1 · r_neg), so penalties
can shrink but never dominate the task reward. Every term's weighted value is logged.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pake.mdp.context import StepContext

NEG_GAIN = 0.1  # r = r_pos · exp(0.1 · r_neg) (Sec. III-C.4)
STANDING_FACTOR = 10.0  # s = 10 when standing, 1 otherwise (table note)
FOOT_CLEARANCE_TARGET = 0.10  # h_tar = 0.10 m (table note)
B_HEIGHT = 0.5  # B = 10·sqrt((0.5 − c_b,0)² + c_b,2²) (table note)


def _s(ctx: StepContext) -> float | np.ndarray:
    return np.where(ctx.cmd.standing, STANDING_FACTOR, 1.0)


def _sq(v: np.ndarray) -> np.ndarray:
    """‖v‖² over the last axis."""
    return np.vecdot(v, v)


# ---- task terms (r_pos) -------------------------------------------------------------------
def velocity_tracking(ctx: StepContext, sigma: float = 1.0) -> np.ndarray:
    """exp(−(‖v_xy − v*_xy‖² + 1.5 (ω_z − ω*_z)²) / σ) in H; the table's kernel is σ = 1."""
    ev = _sq(ctx.lin_vel_h[..., :2] - ctx.cmd.vel[..., :2])
    ew = (ctx.ang_vel_h[..., 2] - ctx.cmd.vel[..., 2]) ** 2
    return np.exp(-(ev + 1.5 * ew) / sigma)


def ee_pose_tracking(ctx: StepContext, sigma: float = 0.05) -> np.ndarray:
    """exp(−(‖p − p*‖² + ‖r6 − r6*‖²)/σ): the table's squared pose error, made a bounded task
    reward (it sits among the task terms; the table gives only the error)."""
    dp = ctx.ee_pos_h - ctx.cmd.ee_pos
    dr = ctx.ee_rot_h[..., :, :2] - ctx.cmd.ee_rot[..., :, :2]  # the 6-D representations
    return np.exp(-(_sq(dp) + _sq(dr).sum(-1)) / sigma)


def airtime(ctx: StepContext, target: float = 0.25) -> np.ndarray:
    """Σ_i r_air,i(T_s, T_a): at each touchdown, the finished swing's air time minus a target
    (capped), so steps of ≳ target seconds pay; while standing, feet in stance pay instead."""
    gain = np.minimum(np.maximum(ctx.feet.last_air - target, -target), target)
    moving = np.vecdot(gain, ctx.feet.touchdown)
    if not np.any(ctx.cmd.standing):
        return moving
    return np.where(ctx.cmd.standing, ctx.feet.contact.mean(-1), moving)


# ---- penalties (r_neg) ---------------------------------------------------------------------
def foot_slip(ctx: StepContext) -> np.ndarray:
    """λ_c Σ_i ‖(v_f,i)_xy‖² over feet in contact (flat ground: the contact frame is H)."""
    return ctx.lam * np.vecdot(_sq(ctx.foot_vel_h[..., :2]), ctx.state.foot_contact)


def foot_clearance(ctx: StepContext) -> np.ndarray:
    """Σ_i (p_f,i,z − h_tar)² ‖(R_bᵀ v_f,i)_xy‖: swinging feet should lift to h_tar."""
    v_b = ctx.state.foot_vel @ ctx.r_base_w[..., :, :2]  # rows: (R_bᵀ v)_xy
    speed = np.sqrt(_sq(v_b))
    dz = ctx.foot_pos_h[..., 2] - FOOT_CLEARANCE_TARGET
    return np.vecdot(dz * dz, speed)


def torso_posture(ctx: StepContext) -> np.ndarray:
    """s [(h − c_b,0)² + (ξ − c_b,1)² + (θ − c_b,2)²]."""
    return _s(ctx) * _sq(ctx.torso - ctx.cmd.base)


def nominal_pose(ctx: StepContext) -> np.ndarray:
    """s λ_c / (B + 1) (‖q_leg − q⁰_leg‖ + ‖q_arm − q⁰_arm‖), B = 10 √((0.5 − c_b,0)² + c_b,2²):
    far-from-default torso commands need far-from-nominal legs, so the pull is relaxed."""
    c = ctx.cmd.base
    b = 10.0 * np.sqrt((B_HEIGHT - c[..., 0]) ** 2 + c[..., 2] ** 2)
    dq = ctx.state.q - ctx.q_nominal
    n_leg = dq.shape[-1] - ctx.cmd.arm.shape[-1]  # the arm joints are the last ones
    norms = np.sqrt(_sq(dq[..., :n_leg])) + np.sqrt(_sq(dq[..., n_leg:]))
    return _s(ctx) * ctx.lam / (b + 1.0) * norms


def base_regularization(ctx: StepContext) -> np.ndarray:
    """v_z² + 0.02|ω_x| + 0.02|ω_y| (base frame)."""
    w = np.abs(ctx.ang_vel_b)
    return ctx.lin_vel_b[..., 2] ** 2 + 0.02 * w[..., 0] + 0.02 * w[..., 1]


def torque(ctx: StepContext) -> np.ndarray:
    """‖τ‖² over all actuators."""
    return _sq(ctx.state.tau)


def joint_velocity(ctx: StepContext) -> np.ndarray:
    """λ_c ‖q̇‖²."""
    return ctx.lam * _sq(ctx.state.qd)


def joint_acceleration(ctx: StepContext) -> np.ndarray:
    """λ_c ‖q̈‖², q̈ from consecutive control steps."""
    return ctx.lam * _sq(ctx.q_accel)


def action_smoothness(ctx: StepContext) -> np.ndarray:
    """λ_c S(a), S(a) = 0.5 ‖a_{t−3} + a_{t−1} − 2 a_{t−2}‖² + ‖a_{t−1} − a_{t−2}‖²."""
    a = ctx.actions
    a1, a2, a3 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    d2, d1 = a3 + a1 - 2 * a2, a1 - a2
    return ctx.lam * (0.5 * _sq(d2) + _sq(d1))


TERMS: dict[str, tuple[Callable[[StepContext], float | np.ndarray], str]] = {
    "velocity_tracking": (velocity_tracking, "pos"),
    "ee_pose_tracking": (ee_pose_tracking, "pos"),
    "airtime": (airtime, "pos"),
    "foot_slip": (foot_slip, "neg"),
    "foot_clearance": (foot_clearance, "neg"),
    "torso_posture": (torso_posture, "neg"),
    "nominal_pose": (nominal_pose, "neg"),
    "base_regularization": (base_regularization, "neg"),
    "torque": (torque, "neg"),
    "joint_velocity": (joint_velocity, "neg"),
    "joint_acceleration": (joint_acceleration, "neg"),
    "action_smoothness": (action_smoothness, "neg"),
}


# Term parameters taken from RewardConfig fields: term -> {keyword: config field}.
TERM_PARAMS: dict[str, dict[str, str]] = {
    "velocity_tracking": {"sigma": "velocity_sigma"},
    "ee_pose_tracking": {"sigma": "ee_pose_sigma"},
}


@dataclass
class RewardConfig:
    """Scale of each term (0 switches it off; penalty scales are magnitudes) and the kernel
    widths of the two tracking terms."""

    velocity_tracking: float = 1.0
    ee_pose_tracking: float = 0.5
    airtime: float = 2.0
    foot_slip: float = 0.5
    foot_clearance: float = 10.0
    torso_posture: float = 150.0  # 50 left the height error at 8 cm (posture cost 3 % of r)
    nominal_pose: float = 0.5
    base_regularization: float = 2.0
    torque: float = 2e-4
    joint_velocity: float = 2e-3
    joint_acceleration: float = 5e-7  # 2e-6 was the largest penalty at λ_c = 0.3 already
    action_smoothness: float = 0.1
    # σ = 0.25 instead of the table's 1 (departure): with σ = 1 standing still scores 87 % of
    # perfect tracking at our starting command ranges, and 3 M steps learned to stand; legged_gym
    # uses 0.25. The paper's 9 B-step budget can afford the flatter kernel, 2 cores cannot.
    velocity_sigma: float = 0.25
    ee_pose_sigma: float = 0.05


class Reward:
    """The active terms of a :class:`RewardConfig`, combined as r_pos · exp(0.1 r_neg); on one
    env's context (floats) or a batch's (arrays, one value per env)."""

    def __init__(self, cfg: RewardConfig):
        self.terms = []
        for name, (fn, group) in TERMS.items():
            scale = getattr(cfg, name)
            if scale != 0.0:
                params = {k: getattr(cfg, f) for k, f in TERM_PARAMS.get(name, {}).items()}
                sign = 1.0 if group == "pos" else -1.0  # penalties are given as magnitudes
                self.terms.append((name, functools.partial(fn, **params) if params else fn, group, sign * scale))

        self.names = [t[0] for t in self.terms]
        self._weights = np.array([t[3] for t in self.terms])
        pos = np.array([t[2] == "pos" for t in self.terms], dtype=float)
        self._groups = np.stack((pos, 1.0 - pos))  # rows sum the task terms, the penalties

    def weighted(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        """(r, the weighted terms stacked in the order of :attr:`names`): shapes () and
        (n_terms,) for one env, (n,) and (n_terms, n) for a batch."""
        values = np.empty((len(self.terms), *np.shape(ctx.height)))
        for i, (_, fn, _, _) in enumerate(self.terms):
            values[i] = fn(ctx)
        values *= self._weights.reshape(-1, *[1] * (values.ndim - 1))
        r_pos, r_neg = self._groups @ values
        # r_pos ≥ 0 keeps the product monotone in the penalties (airtime can be negative).
        return np.maximum(r_pos, 0.0) * np.exp(NEG_GAIN * r_neg), values

    def __call__(self, ctx: StepContext) -> tuple[float | np.ndarray, dict[str, float | np.ndarray]]:
        """r and each weighted term, of one env (floats) or of a batch (one value per env)."""
        r, values = self.weighted(ctx)
        if r.ndim == 0:
            return float(r), {k: float(v) for k, v in zip(self.names, values)}
        return r, dict(zip(self.names, values))
