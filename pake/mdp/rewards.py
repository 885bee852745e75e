"""LLC reward terms (paper Sec. III-C.4, Table "Compact reward terms").

Each term is a plain function of the step context, declared once as a :class:`RewardConfig`
field (:func:`term`: function, group, weight, parameters; docs/add-a-reward-term.md). Its weight
is the field's value (0 disables it). Task terms sum to r_pos, penalties (given as positive
magnitudes) to r_neg = −Σ weight·term, and r = r_pos · exp(0.1 · r_neg), so penalties can shrink
but never dominate the task reward. Every term's weighted value is logged under its field name.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from pake.config import ADDED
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
    return ctx.lambda_c * np.vecdot(_sq(ctx.foot_vel_h[..., :2]), ctx.state.foot_contact)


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
    return _s(ctx) * ctx.lambda_c / (b + 1.0) * norms


def base_regularization(ctx: StepContext) -> np.ndarray:
    """v_z² + 0.02|ω_x| + 0.02|ω_y| (base frame)."""
    w = np.abs(ctx.ang_vel_b)
    return ctx.lin_vel_b[..., 2] ** 2 + 0.02 * w[..., 0] + 0.02 * w[..., 1]


def torque(ctx: StepContext) -> np.ndarray:
    """‖τ‖² over all actuators."""
    return _sq(ctx.state.tau)


def joint_velocity(ctx: StepContext) -> np.ndarray:
    """λ_c ‖q̇‖²."""
    return ctx.lambda_c * _sq(ctx.state.qd)


def joint_acceleration(ctx: StepContext) -> np.ndarray:
    """λ_c ‖q̈‖², q̈ from consecutive control steps."""
    return ctx.lambda_c * _sq(ctx.q_accel)


def action_smoothness(ctx: StepContext) -> np.ndarray:
    """λ_c S(a), S(a) = 0.5 ‖a_{t−3} + a_{t−1} − 2 a_{t−2}‖² + ‖a_{t−1} − a_{t−2}‖²."""
    a = ctx.actions
    a1, a2, a3 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    d2, d1 = a3 + a1 - 2 * a2, a1 - a2
    return ctx.lambda_c * (0.5 * _sq(d2) + _sq(d1))


TERM = "pake_reward_term"  # RewardConfig field metadata key: the term a weight field declares


@dataclass(frozen=True)
class RewTerm:
    """What a reward term is besides its weight: the function, its group ("pos": a task term of
    r_pos; "neg": a penalty of r_neg, given as a positive magnitude) and the keyword parameters
    it takes from other :class:`RewardConfig` fields (keyword → field name)."""

    func: Callable[..., float | np.ndarray]
    group: Literal["pos", "neg"]
    params: Mapping[str, str]


def term(
    func: Callable[..., float | np.ndarray],
    group: Literal["pos", "neg"],
    weight: float,
    params: Mapping[str, str] | None = None,
    added: bool = False,
) -> Any:
    """The one declaration of a reward term: a :class:`RewardConfig` field named after the term,
    whose value is its weight — so the config, which artifact ids hash and ``--set`` overrides,
    stays plain floats — and whose metadata ties the function, the group and the parameter fields
    to it. A term added after artifacts were built is ``added`` with weight 0 (off, the old
    behaviour): at 0 it stays out of the id, like any :func:`pake.config.added_field`."""
    if group not in ("pos", "neg"):
        raise ValueError(f"reward term {func.__name__}: group {group!r}, expected 'pos' or 'neg'")
    if added and weight != 0.0:
        raise ValueError(f"reward term {func.__name__}: an added term defaults to weight 0 (the old behaviour)")
    metadata: dict[str, Any] = {TERM: RewTerm(func, group, dict(params or {}))}
    if added:
        metadata[ADDED] = True
    return field(default=weight, metadata=metadata)


def declared_terms(cfg: RewardConfig) -> list[tuple[str, RewTerm]]:
    """(field name, term) of every reward term declared in ``cfg``'s class, in field order."""
    return [(f.name, f.metadata[TERM]) for f in fields(cfg) if TERM in f.metadata]


@dataclass
class RewardConfig:
    """One field per reward term, declared with :func:`term` (its value the weight: 0 switches the
    term off, penalty weights are magnitudes), and the kernel widths of the two tracking terms.
    Field order is the order terms are summed and logged in."""

    velocity_tracking: float = term(velocity_tracking, "pos", 1.0, params={"sigma": "velocity_sigma"})
    ee_pose_tracking: float = term(ee_pose_tracking, "pos", 0.5, params={"sigma": "ee_pose_sigma"})
    airtime: float = term(airtime, "pos", 2.0)
    foot_slip: float = term(foot_slip, "neg", 0.5)
    foot_clearance: float = term(foot_clearance, "neg", 10.0)
    # 50 left the height error at 8 cm (posture cost 3 % of r)
    torso_posture: float = term(torso_posture, "neg", 150.0)
    nominal_pose: float = term(nominal_pose, "neg", 0.5)
    base_regularization: float = term(base_regularization, "neg", 2.0)
    torque: float = term(torque, "neg", 2e-4)
    joint_velocity: float = term(joint_velocity, "neg", 2e-3)
    # 2e-6 was the largest penalty at λ_c = 0.3 already
    joint_acceleration: float = term(joint_acceleration, "neg", 5e-7)
    action_smoothness: float = term(action_smoothness, "neg", 0.1)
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
        for name, t in declared_terms(cfg):
            weight = getattr(cfg, name)
            if weight != 0.0:
                params = {k: getattr(cfg, f) for k, f in t.params.items()}
                sign = 1.0 if t.group == "pos" else -1.0  # penalties are given as magnitudes
                fn = functools.partial(t.func, **params) if params else t.func
                self.terms.append((name, fn, t.group, sign * weight))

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
