"""LLC reward terms (paper Sec. III-C.4, Table "Compact reward terms").

Each term is a plain function of the step context, paired with a scale from
:class:`RewardConfig` (0 disables it) and a group: task terms sum to r_pos, penalties (given as
positive magnitudes) to r_neg = −Σ scale·term, and r = r_pos · exp(0.1 · r_neg), so penalties
can shrink but never dominate the task reward. Every term's weighted value is logged.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pake.mdp.context import StepContext

NEG_GAIN = 0.1  # r = r_pos · exp(0.1 · r_neg) (Sec. III-C.4)
STANDING_FACTOR = 10.0  # s = 10 when standing, 1 otherwise (table note)
FOOT_CLEARANCE_TARGET = 0.10  # h_tar = 0.10 m (table note)
B_HEIGHT = 0.5  # B = 10·sqrt((0.5 − c_b,0)² + c_b,2²) (table note)


def _s(ctx: StepContext) -> float:
    return STANDING_FACTOR if ctx.cmd.standing else 1.0


# ---- task terms (r_pos) -------------------------------------------------------------------
def velocity_tracking(ctx: StepContext, sigma: float = 1.0) -> float:
    """exp(−(‖v_xy − v*_xy‖² + 1.5 (ω_z − ω*_z)²) / σ) in H; the table's kernel is σ = 1."""
    v, c = ctx.lin_vel_h, ctx.cmd.vel
    ev = (v[0] - c[0]) ** 2 + (v[1] - c[1]) ** 2
    ew = (ctx.ang_vel_h[2] - c[2]) ** 2
    return math.exp(-(ev + 1.5 * ew) / sigma)


def ee_pose_tracking(ctx: StepContext, sigma: float = 0.05) -> float:
    """exp(−(‖p − p*‖² + ‖r6 − r6*‖²)/σ): the table's squared pose error, made a bounded task
    reward (it sits among the task terms; the table gives only the error)."""
    dp = ctx.ee_pos_h - ctx.cmd.ee_pos
    dr = (ctx.ee_rot_h[:, :2] - ctx.cmd.ee_rot[:, :2]).ravel()  # the 6-D representations
    return math.exp(-(float(dp @ dp) + float(dr @ dr)) / sigma)


def airtime(ctx: StepContext, target: float = 0.25) -> float:
    """Σ_i r_air,i(T_s, T_a): at each touchdown, the finished swing's air time minus a target
    (capped), so steps of ≳ target seconds pay; while standing, feet in stance pay instead."""
    if ctx.cmd.standing:
        return float(np.mean(ctx.feet.contact))
    if not ctx.feet.touchdown.any():
        return 0.0
    gain = np.clip(ctx.feet.last_air - target, -target, target)
    return float(gain[ctx.feet.touchdown].sum())


# ---- penalties (r_neg) ---------------------------------------------------------------------
def foot_slip(ctx: StepContext) -> float:
    """λ_c Σ_i ‖(v_f,i)_xy‖² over feet in contact (flat ground: the contact frame is H)."""
    v = ctx.foot_vel_h[ctx.state.foot_contact, :2]
    return ctx.lam * float(np.einsum("ij,ij->", v, v))


def foot_clearance(ctx: StepContext) -> float:
    """Σ_i (p_f,i,z − h_tar)² ‖(R_bᵀ v_f,i)_xy‖: swinging feet should lift to h_tar."""
    v_b = ctx.state.foot_vel @ ctx.r_base_w[:, :2]  # rows: (R_bᵀ v)_xy
    speed = np.sqrt(np.einsum("ij,ij->i", v_b, v_b))
    dz = ctx.foot_pos_h[:, 2] - FOOT_CLEARANCE_TARGET
    return float((dz * dz) @ speed)


def torso_posture(ctx: StepContext) -> float:
    """s [(h − c_b,0)² + (ξ − c_b,1)² + (θ − c_b,2)²]."""
    c = ctx.cmd.base
    return _s(ctx) * ((ctx.height - c[0]) ** 2 + (ctx.roll - c[1]) ** 2 + (ctx.pitch - c[2]) ** 2)


def nominal_pose(ctx: StepContext) -> float:
    """s λ_c / (B + 1) (‖q_leg − q⁰_leg‖ + ‖q_arm − q⁰_arm‖), B = 10 √((0.5 − c_b,0)² + c_b,2²):
    far-from-default torso commands need far-from-nominal legs, so the pull is relaxed."""
    c = ctx.cmd.base
    b = 10.0 * math.sqrt((B_HEIGHT - c[0]) ** 2 + c[2] ** 2)
    dq = ctx.state.q - ctx.q_nominal
    n_leg = len(dq) - 6
    leg, arm = dq[:n_leg], dq[n_leg:]
    return _s(ctx) * ctx.lam / (b + 1.0) * (math.sqrt(leg @ leg) + math.sqrt(arm @ arm))


def base_regularization(ctx: StepContext) -> float:
    """v_z² + 0.02|ω_x| + 0.02|ω_y| (base frame)."""
    return ctx.lin_vel_b[2] ** 2 + 0.02 * abs(ctx.ang_vel_b[0]) + 0.02 * abs(ctx.ang_vel_b[1])


def torque(ctx: StepContext) -> float:
    """‖τ‖² over all actuators."""
    return float(np.dot(ctx.state.tau, ctx.state.tau))


def joint_velocity(ctx: StepContext) -> float:
    """λ_c ‖q̇‖²."""
    return ctx.lam * float(np.dot(ctx.state.qd, ctx.state.qd))


def joint_acceleration(ctx: StepContext) -> float:
    """λ_c ‖q̈‖², q̈ from consecutive control steps."""
    acc = ctx.q_accel
    return ctx.lam * float(np.dot(acc, acc))


def action_smoothness(ctx: StepContext) -> float:
    """λ_c S(a), S(a) = 0.5 ‖a_{t−3} + a_{t−1} − 2 a_{t−2}‖² + ‖a_{t−1} − a_{t−2}‖²."""
    a1, a2, a3 = ctx.actions
    d2, d1 = a3 + a1 - 2 * a2, a1 - a2
    return ctx.lam * (0.5 * float(d2 @ d2) + float(d1 @ d1))


TERMS: dict[str, tuple[Callable[[StepContext], float], str]] = {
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
    """The active terms of a :class:`RewardConfig`, combined as r_pos · exp(0.1 r_neg)."""

    def __init__(self, cfg: RewardConfig):
        self.terms = []
        for name, (fn, group) in TERMS.items():
            scale = getattr(cfg, name)
            if scale != 0.0:
                params = {k: getattr(cfg, f) for k, f in TERM_PARAMS.get(name, {}).items()}
                self.terms.append((name, functools.partial(fn, **params) if params else fn, group, scale))

    def __call__(self, ctx: StepContext) -> tuple[float, dict[str, float]]:
        r_pos, r_neg, parts = 0.0, 0.0, {}
        for name, fn, group, scale in self.terms:
            v = scale * fn(ctx)
            if group == "pos":
                r_pos += v
                parts[name] = v
            else:
                r_neg -= v
                parts[name] = -v
        # r_pos ≥ 0 keeps the product monotone in the penalties (airtime can be negative).
        return max(r_pos, 0.0) * math.exp(NEG_GAIN * r_neg), parts
