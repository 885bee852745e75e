"""Actor and critic observations (paper Sec. III-C.3).

Actor (proprioceptive, noisy): 10-step histories of leg, arm and torso proprioception, a 3-step
action history, a 10-step history of EE targets in H, the 9-D partial reference and the velocity
command. Critic (privileged, noise-free): the actor's observation without noise, plus 10-step
histories of the EE state and foot contacts, base linear velocity, height, roll, pitch, and feet
air and stance times. Histories are newest first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pake.mdp.context import StepContext
from pake.mdp.frames import rot6d


@dataclass
class ObservationConfig:
    history: int = 10  # proprioception, EE targets, EE states, contacts (Sec. III-C.3)
    action_history: int = 3  # Sec. III-C.3
    # Base noise std per quantity (scaled per episode by the randomised noise scale).
    noise_q: float = 0.01  # rad
    noise_qd: float = 0.5  # rad/s
    noise_ang_vel: float = 0.1  # rad/s
    noise_gravity: float = 0.03  # unit vector components


class History:
    """A fixed-length history of frames, newest first, flattened on read (no copy)."""

    def __init__(self, length: int, dim: int):
        self.buf = np.zeros((length, dim))

    def reset(self, frame: np.ndarray) -> None:
        self.buf[:] = frame

    def push(self, frame: np.ndarray) -> None:
        self.buf[1:] = self.buf[:-1]
        self.buf[0] = frame

    def flat(self) -> np.ndarray:
        return self.buf.reshape(-1)


def leg_frame(ctx: StepContext, n_legs: int) -> np.ndarray:
    s = ctx.state
    return np.concatenate((s.q[:n_legs] - ctx.q_nominal[:n_legs], s.qd[:n_legs]))


def arm_frame(ctx: StepContext, n_legs: int) -> np.ndarray:
    s = ctx.state
    return np.concatenate((s.q[n_legs:] - ctx.q_nominal[n_legs:], s.qd[n_legs:]))


def torso_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.ang_vel_b, ctx.gravity_b))


def ee_target_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.cmd.ee_pos, rot6d(ctx.cmd.ee_rot)))


def ee_state_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.ee_pos_h, rot6d(ctx.ee_rot_h)))


class ObservationBuilder:
    """Keeps the histories of one env and assembles the actor and critic vectors."""

    def __init__(self, cfg: ObservationConfig, n_legs: int, n_arm: int, n_actions: int, n_feet: int):
        self.cfg, self.n_legs = cfg, n_legs
        h = cfg.history
        self.noisy = {"legs": History(h, 2 * n_legs), "arm": History(h, 2 * n_arm), "torso": History(h, 6)}
        self.clean = {k: History(h, v.buf.shape[1]) for k, v in self.noisy.items()}
        self.actions = History(cfg.action_history, n_actions)
        self.ee_targets = History(h, 9)
        self.ee_states = History(h, 9)
        self.contacts = History(h, n_feet)
        self.noise_std = {
            "legs": np.r_[np.full(n_legs, cfg.noise_q), np.full(n_legs, cfg.noise_qd)],
            "arm": np.r_[np.full(n_arm, cfg.noise_q), np.full(n_arm, cfg.noise_qd)],
            "torso": np.r_[np.full(3, cfg.noise_ang_vel), np.full(3, cfg.noise_gravity)],
        }
        self._ctx: StepContext | None = None

    def _frames(self, ctx: StepContext) -> dict[str, np.ndarray]:
        return {"legs": leg_frame(ctx, self.n_legs), "arm": arm_frame(ctx, self.n_legs), "torso": torso_frame(ctx)}

    def reset(self, ctx: StepContext, rng: np.random.Generator, noise_scale: float) -> None:
        for k, frame in self._frames(ctx).items():
            self.clean[k].reset(frame)
            self.noisy[k].reset(frame + rng.normal(0.0, 1.0, frame.shape) * self.noise_std[k] * noise_scale)
        self.actions.reset(np.zeros(self.actions.buf.shape[1]))
        self.ee_targets.reset(ee_target_frame(ctx))
        self.ee_states.reset(ee_state_frame(ctx))
        self.contacts.reset(ctx.state.foot_contact.astype(float))
        self._ctx = ctx

    def update(self, ctx: StepContext, action: np.ndarray, rng: np.random.Generator, noise_scale: float) -> None:
        for k, frame in self._frames(ctx).items():
            self.clean[k].push(frame)
            self.noisy[k].push(frame + rng.normal(0.0, 1.0, frame.shape) * self.noise_std[k] * noise_scale)
        self.actions.push(action)
        self.ee_targets.push(ee_target_frame(ctx))
        self.ee_states.push(ee_state_frame(ctx))
        self.contacts.push(ctx.state.foot_contact.astype(float))
        self._ctx = ctx

    def refresh_command(self, ctx: StepContext) -> None:
        """The commands changed within a step (HLC): rewrite the newest EE-target frame."""
        self.ee_targets.buf[0] = ee_target_frame(ctx)
        self._ctx = ctx

    def _actor(self, hist: dict[str, History]) -> list[np.ndarray]:
        ctx = self._ctx
        return [
            hist["legs"].flat(),
            hist["arm"].flat(),
            hist["torso"].flat(),
            self.actions.flat(),
            self.ee_targets.flat(),
            ctx.cmd.reference,
            ctx.cmd.vel,
        ]

    def actor(self) -> np.ndarray:
        return np.concatenate(self._actor(self.noisy)).astype(np.float32)

    def critic(self) -> np.ndarray:
        ctx = self._ctx
        extra = [
            self.ee_states.flat(),
            self.contacts.flat(),
            ctx.lin_vel_b,
            [ctx.height, ctx.roll, ctx.pitch],
            ctx.feet.air,
            ctx.feet.stance,
        ]
        return np.concatenate(self._actor(self.clean) + extra).astype(np.float32)

    def layout(self, which: str = "actor") -> list[tuple[str, int]]:
        """(name, size) of each block, in order: documents and tests the vector layout."""
        h, a = self.cfg.history, self.cfg.action_history
        blocks = [
            ("legs_history", h * self.noisy["legs"].buf.shape[1]),
            ("arm_history", h * self.noisy["arm"].buf.shape[1]),
            ("torso_history", h * 6),
            ("action_history", a * self.actions.buf.shape[1]),
            ("ee_target_history", h * 9),
            ("partial_reference", 9),
            ("velocity_command", 3),
        ]
        if which == "critic":
            n_feet = self.contacts.buf.shape[1]
            blocks += [
                ("ee_state_history", h * 9),
                ("contact_history", h * n_feet),
                ("base_lin_vel", 3),
                ("height_roll_pitch", 3),
                ("feet_air_time", n_feet),
                ("feet_stance_time", n_feet),
            ]
        return blocks
