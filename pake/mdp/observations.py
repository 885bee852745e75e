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

from collections.abc import Callable
from dataclasses import dataclass
from types import EllipsisType

import numpy as np

from pake.mdp.commands import N_TORSO
from pake.mdp.context import StepContext
from pake.mdp.frames import rot6d

EE_FRAME = 9  # an EE pose frame: position and the 6-D rotation representation (frames.rot6d)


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

    @property
    def size(self) -> int:
        """Width of :meth:`flat`: length × dim."""
        return self.buf.shape[-2] * self.buf.shape[-1]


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


@dataclass(frozen=True)
class Block:
    """One block of the observation vectors: its name, its width, how to read it (``read(noisy)``:
    the actor's noisy values, or the critic's clean ones, where they differ), what it holds and in
    how many frames (histories, newest first): the layout a deployment wires up (pake/deploy)."""

    name: str
    size: int
    read: Callable[[bool], np.ndarray]
    what: str
    frames: int = 1
    critic_only: bool = False


class ObservationBuilder:
    """Keeps the histories of one env (or of a batch of envs) and assembles the actor and critic
    vectors from one ordered list of blocks, :attr:`blocks`: the actor's blocks, then the
    critic's privileged ones; the critic starts with the actor's blocks, noise-free."""

    def __init__(
        self, cfg: ObservationConfig, n_legs: int, n_arm: int, n_actions: int, n_feet: int, batch: tuple[int, ...] = ()
    ):
        self.cfg, self.n_legs = cfg, n_legs
        h = cfg.history

        def joint_std(n: int) -> np.ndarray:  # positions, then velocities
            return np.r_[np.full(n, cfg.noise_q), np.full(n, cfg.noise_qd)]

        # Proprioception: (frame, noise std per entry) of each noisy block; one noise draw per
        # env and step covers them all, in this order.
        self.proprio: dict[str, tuple[Callable[[StepContext], np.ndarray], np.ndarray]] = {
            "legs": (lambda ctx: leg_frame(ctx, n_legs), joint_std(n_legs)),
            "arm": (lambda ctx: arm_frame(ctx, n_legs), joint_std(n_arm)),
            "torso": (torso_frame, np.r_[np.full(3, cfg.noise_ang_vel), np.full(3, cfg.noise_gravity)]),
        }
        self.noisy = {k: History(h, len(std), batch) for k, (_, std) in self.proprio.items()}
        self.clean = {k: History(h, len(std), batch) for k, (_, std) in self.proprio.items()}
        self.actions = History(cfg.action_history, n_actions, batch)
        self.ee_targets = History(h, EE_FRAME, batch)
        self.ee_states = History(h, EE_FRAME, batch)
        self.contacts = History(h, n_feet, batch)
        ends = np.cumsum([len(std) for _, std in self.proprio.values()])
        self._slices = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends)]
        self._n_noise = int(ends[-1])
        self._ctx: StepContext | None = None

        def proprio(key: str) -> Callable[[bool], np.ndarray]:
            return lambda noisy: (self.noisy if noisy else self.clean)[key].flat()

        def live(get: Callable[[StepContext], np.ndarray]) -> Callable[[bool], np.ndarray]:
            """A block of the current step, read when the vector is assembled (the HLC may have
            changed the commands since the step)."""
            return lambda _: get(self.ctx)

        # The observation layout (paper Sec. III-C.3), in vector order.
        a = cfg.action_history
        self.blocks: tuple[Block, ...] = (
            Block("legs_history", self.noisy["legs"].size, proprio("legs"),
                  "leg joint positions minus the nominal leg joints [rad], then leg joint velocities [rad/s]", h),
            Block("arm_history", self.noisy["arm"].size, proprio("arm"),
                  "arm joint positions minus the arm joints of the reference in effect [rad], then arm joint "
                  "velocities [rad/s]", h),
            Block("torso_history", self.noisy["torso"].size, proprio("torso"),
                  "base angular velocity in the base frame [rad/s], then the gravity direction in the base frame", h),
            Block("action_history", self.actions.size, lambda _: self.actions.flat(),
                  "the LLC's own clipped actions of the previous steps", a),
            Block("ee_target_history", self.ee_targets.size, lambda _: self.ee_targets.flat(),
                  "EE target position in H [m], then its orientation as rot6d (first two columns of R, column by "
                  "column)", h),
            Block("partial_reference", N_TORSO + n_arm, live(lambda c: c.cmd.reference),
                  "the partial reference: height [m], roll, pitch [rad], arm joints [rad]"),
            Block("velocity_command", 3, live(lambda c: c.cmd.vel),
                  "base velocity command vx, vy [m/s] and yaw rate wz [rad/s], in H"),
            Block("ee_state_history", self.ee_states.size, lambda _: self.ee_states.flat(),
                  "EE position in H [m] and rot6d orientation", h, critic_only=True),
            Block("contact_history", self.contacts.size, lambda _: self.contacts.flat(),
                  "foot contacts (1: in contact)", h, critic_only=True),
            Block("base_lin_vel", 3, live(lambda c: c.lin_vel_b), "base linear velocity in the base frame [m/s]",
                  critic_only=True),
            Block("height_roll_pitch", 3, live(lambda c: c.torso), "base height [m], roll, pitch [rad] in H",
                  critic_only=True),
            Block("feet_air_time", n_feet, live(lambda c: c.feet.air), "each foot's time in the air [s]",
                  critic_only=True),
            Block("feet_stance_time", n_feet, live(lambda c: c.feet.stance), "each foot's time on the ground [s]",
                  critic_only=True),
        )  # fmt: skip

    @property
    def ctx(self) -> StepContext:
        """The step the live blocks read: that of the last :meth:`reset`, :meth:`update` or
        :meth:`refresh_command`."""
        if self._ctx is None:
            raise RuntimeError("ObservationBuilder: no step yet; reset() it before reading an observation")
        return self._ctx

    def _frames(self, ctx: StepContext) -> dict[str, np.ndarray]:
        return {k: frame(ctx) for k, (frame, _) in self.proprio.items()}

    def _noisy(self, frames: dict[str, np.ndarray], z: np.ndarray, noise_scale) -> dict[str, np.ndarray]:
        """frame + N(0, 1) · std · scale per block (one draw of all blocks per env)."""
        scale = np.asarray(noise_scale)[..., None]
        return {k: f + z[..., sl] * self.proprio[k][1] * scale for (k, f), sl in zip(frames.items(), self._slices)}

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

    def _vector(self, critic: bool) -> np.ndarray:
        parts = [b.read(not critic) for b in self.blocks if critic or not b.critic_only]
        return np.concatenate(parts, axis=-1).astype(np.float32)

    def actor(self) -> np.ndarray:
        return self._vector(critic=False)

    def critic(self) -> np.ndarray:
        return self._vector(critic=True)

    def blocks_of(self, which: str = "actor") -> list[Block]:
        """The blocks of the ``actor`` or ``critic`` vector, in order."""
        if which not in ("actor", "critic"):
            raise ValueError(f"layout({which!r}): expected 'actor' or 'critic'")
        return [b for b in self.blocks if which == "critic" or not b.critic_only]

    def layout(self, which: str = "actor") -> list[tuple[str, int]]:
        """(name, size) of each block of the ``actor`` or ``critic`` vector, in order."""
        return [(b.name, b.size) for b in self.blocks_of(which)]

    def block_slice(self, name: str, which: str = "critic") -> tuple[int, int]:
        """(start, stop) of block ``name`` in the ``actor`` or ``critic`` vector."""
        start = 0
        for b in self.blocks_of(which):
            if b.name == name:
                return start, start + b.size
            start += b.size
        raise KeyError(f"no block {name!r} in the {which} observation")
