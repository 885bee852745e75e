"""Actor and critic observations (paper Sec. III-C.3).

Actor (proprioceptive, noisy): 10-step histories of leg, arm and torso proprioception, a 3-step
action history, a 10-step history of EE targets in H, the 9-D partial reference and the velocity
command. Critic (privileged, noise-free): the actor's observation without noise, plus 10-step
histories of the EE state and foot contacts, base linear velocity, height, roll, pitch, and feet
air and stance times. Histories are newest first.

Everything works on one env or on a batch of envs (a leading env dimension): the LLC env keeps
one builder for all of a worker's envs. Each env's noise is drawn from that env's generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import EllipsisType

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
    """A fixed-length history of frames, newest first, flattened on read (no copy); of one env
    (length, dim) or of a batch of envs (batch..., length, dim)."""

    def __init__(self, length: int, dim: int, batch: tuple[int, ...] = ()):
        self.buf = np.zeros((*batch, length, dim))

    def reset(self, frame: np.ndarray, j: int | EllipsisType = ...) -> None:
        """Fill the history (of env ``j`` of a batch) with ``frame``."""
        self.buf[j] = frame[..., None, :]

    def push(self, frame: np.ndarray) -> None:
        self.buf[..., 1:, :] = self.buf[..., :-1, :]
        self.buf[..., 0, :] = frame

    def flat(self) -> np.ndarray:
        return self.buf.reshape(*self.buf.shape[:-2], -1)


def leg_frame(ctx: StepContext, n_legs: int) -> np.ndarray:
    s = ctx.state
    return np.concatenate((s.q[..., :n_legs] - ctx.q_nominal[..., :n_legs], s.qd[..., :n_legs]), axis=-1)


def arm_frame(ctx: StepContext, n_legs: int) -> np.ndarray:
    s = ctx.state
    return np.concatenate((s.q[..., n_legs:] - ctx.q_nominal[..., n_legs:], s.qd[..., n_legs:]), axis=-1)


def torso_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.ang_vel_b, ctx.gravity_b), axis=-1)


def ee_target_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.cmd.ee_pos, rot6d(ctx.cmd.ee_rot)), axis=-1)


def ee_state_frame(ctx: StepContext) -> np.ndarray:
    return np.concatenate((ctx.ee_pos_h, rot6d(ctx.ee_rot_h)), axis=-1)


def _noise(rng: np.random.Generator | list[np.random.Generator], size: int) -> np.ndarray:
    """Standard normal draws of one env (one generator) or of each env of a batch (its own)."""
    if isinstance(rng, np.random.Generator):
        return rng.normal(0.0, 1.0, size)
    if len(rng) == 1:
        return rng[0].normal(0.0, 1.0, (1, size))
    return np.stack([r.normal(0.0, 1.0, size) for r in rng])


class ObservationBuilder:
    """Keeps the histories of one env (or of a batch of envs) and assembles the actor and critic
    vectors."""

    def __init__(
        self, cfg: ObservationConfig, n_legs: int, n_arm: int, n_actions: int, n_feet: int, batch: tuple[int, ...] = ()
    ):
        self.cfg, self.n_legs = cfg, n_legs
        h = cfg.history
        dims = {"legs": 2 * n_legs, "arm": 2 * n_arm, "torso": 6}
        self.noisy = {k: History(h, d, batch) for k, d in dims.items()}
        self.clean = {k: History(h, d, batch) for k, d in dims.items()}
        self.actions = History(cfg.action_history, n_actions, batch)
        self.ee_targets = History(h, 9, batch)
        self.ee_states = History(h, 9, batch)
        self.contacts = History(h, n_feet, batch)
        self.noise_std = {
            "legs": np.r_[np.full(n_legs, cfg.noise_q), np.full(n_legs, cfg.noise_qd)],
            "arm": np.r_[np.full(n_arm, cfg.noise_q), np.full(n_arm, cfg.noise_qd)],
            "torso": np.r_[np.full(3, cfg.noise_ang_vel), np.full(3, cfg.noise_gravity)],
        }
        ends = np.cumsum([len(v) for v in self.noise_std.values()])
        self._slices = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends)]
        self._n_noise = int(ends[-1])
        self._ctx: StepContext | None = None

    def _frames(self, ctx: StepContext) -> dict[str, np.ndarray]:
        return {"legs": leg_frame(ctx, self.n_legs), "arm": arm_frame(ctx, self.n_legs), "torso": torso_frame(ctx)}

    def _noisy(self, frames: dict[str, np.ndarray], z: np.ndarray, noise_scale) -> dict[str, np.ndarray]:
        """frame + N(0, 1) · std · scale per block (one draw of all blocks per env)."""
        scale = np.asarray(noise_scale)[..., None]
        return {k: f + z[..., sl] * self.noise_std[k] * scale for (k, f), sl in zip(frames.items(), self._slices)}

    def reset(
        self, ctx: StepContext, rng: np.random.Generator, noise_scale: float, j: int | EllipsisType = ...
    ) -> None:
        """Start the histories of one env (or of env ``j`` of a batch, with that env's generator
        and noise scale) from the current step."""
        frames = {k: f[j] for k, f in self._frames(ctx).items()}
        noisy = self._noisy(frames, _noise(rng, self._n_noise), noise_scale)
        for k, frame in frames.items():
            self.clean[k].reset(frame, j)
            self.noisy[k].reset(noisy[k], j)
        self.actions.reset(np.zeros(self.actions.buf.shape[-1]), j)
        self.ee_targets.reset(ee_target_frame(ctx)[j], j)
        self.ee_states.reset(ee_state_frame(ctx)[j], j)
        self.contacts.reset(ctx.state.foot_contact[j].astype(float), j)
        self._ctx = ctx

    def update(self, ctx: StepContext, action: np.ndarray, rng, noise_scale) -> None:
        """Push the step's frames; ``rng`` / ``noise_scale``: the env's, or one per env of a batch."""
        frames = self._frames(ctx)
        noisy = self._noisy(frames, _noise(rng, self._n_noise), noise_scale)
        for k, frame in frames.items():
            self.clean[k].push(frame)
            self.noisy[k].push(noisy[k])
        self.actions.push(action)
        self.ee_targets.push(ee_target_frame(ctx))
        self.ee_states.push(ee_state_frame(ctx))
        self.contacts.push(ctx.state.foot_contact.astype(float))
        self._ctx = ctx

    def refresh_command(self, ctx: StepContext) -> None:
        """The commands changed within a step (HLC): rewrite the newest EE-target frame."""
        self.ee_targets.buf[..., 0, :] = ee_target_frame(ctx)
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
        return np.concatenate(self._actor(self.noisy), axis=-1).astype(np.float32)

    def critic(self) -> np.ndarray:
        ctx = self._ctx
        extra = [
            self.ee_states.flat(),
            self.contacts.flat(),
            ctx.lin_vel_b,
            ctx.torso,
            ctx.feet.air,
            ctx.feet.stance,
        ]
        return np.concatenate(self._actor(self.clean) + extra, axis=-1).astype(np.float32)

    def layout(self, which: str = "actor") -> list[tuple[str, int]]:
        """(name, size) of each block, in order: documents and tests the vector layout."""
        h, a = self.cfg.history, self.cfg.action_history
        blocks = [
            ("legs_history", h * self.noisy["legs"].buf.shape[-1]),
            ("arm_history", h * self.noisy["arm"].buf.shape[-1]),
            ("torso_history", h * 6),
            ("action_history", a * self.actions.buf.shape[-1]),
            ("ee_target_history", h * 9),
            ("partial_reference", 9),
            ("velocity_command", 3),
        ]
        if which == "critic":
            n_feet = self.contacts.buf.shape[-1]
            blocks += [
                ("ee_state_history", h * 9),
                ("contact_history", h * n_feet),
                ("base_lin_vel", 3),
                ("height_roll_pitch", 3),
                ("feet_air_time", n_feet),
                ("feet_stance_time", n_feet),
            ]
        return blocks
