"""The LLC environment (paper Sec. III-C): track a velocity command and a torso command while
the arm holds its partial-reference joints.

Composition only: physics is :class:`pake.sim.world.SimWorld`; commands, observations, rewards,
terminations and randomisation are the terms in ``pake.mdp``. The policy outputs offsets from the
nominal leg joints for the 12 leg actuators (Sec. III-C.1); the arm's PD targets are the partial
reference's arm joints, with gravity compensation.

One env object holds ``num_envs`` robots, each in its own PyBullet world: the worlds step one
after the other, and every MDP term then runs once on arrays with a leading env dimension. A
worker of the vector env keeps its envs in one such object (:meth:`step_batch`, :meth:`reset_env`)
because per-env NumPy calls on 3-vectors cost more than the physics. With ``num_envs = 1`` it is
a plain gymnasium env (``reset`` / ``step`` return one env's values).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from pake import ranges
from pake.eval.metrics import orientation_error, position_error
from pake.mdp.commands import N_TORSO, CommandRanges, Commands, CommandSampler
from pake.mdp.context import FeetTimers, StepContext, build_context
from pake.mdp.curriculum import CurriculumConfig, range_growth
from pake.mdp.frames import quat_wxyz_to_matrix
from pake.mdp.observations import ObservationBuilder, ObservationConfig
from pake.mdp.randomization import RandomizationConfig, sample_randomization
from pake.mdp.reference_motion import ReferenceMotion
from pake.mdp.rewards import Reward, RewardConfig
from pake.mdp.terminations import TerminationConfig, fallen
from pake.robot import RobotSpec
from pake.sim.world import RobotState, SimWorld, WorldConfig

# Tracking errors (docs/design.md): torso velocity and partial reference, then the EE pose
# against the FK of the commanded reference, in H: what the LLC alone reaches of an EE target.
ERROR_NAMES = ("vel_xy", "yaw_rate", "height", "roll", "pitch", "ref_ee_pos", "ref_ee_ori")


def env_generator(rngs: list[np.random.Generator | None], j: int, seed: int | None) -> np.random.Generator:
    """Env ``j``'s generator for a new episode, kept in ``rngs[j]``: a new one seeded with ``seed``
    when one is given or the env has none yet (unseeded then), else the one it has."""
    rng = rngs[j]
    if seed is not None or rng is None:
        rng = rngs[j] = seeding.np_random(seed)[0]
    return rng


def one_env_only(env, what: str) -> None:
    """The gymnasium one-env API (``reset`` / ``step``) of a batch env needs num_envs = 1."""
    if env.num_envs != 1:
        raise RuntimeError(
            f"{type(env).__name__}.{what} is the one-env API; with num_envs={env.num_envs} use "
            "reset_env(j) and step_batch(actions)"
        )


@dataclass
class LLCEnvConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    commands: CommandRanges = field(default_factory=CommandRanges)
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    episode_s: float = 10.0
    action_scale: float = 0.25  # rad per unit action, on top of the nominal leg joints
    action_clip: float = 4.0  # |a| bound of the action space
    init_joint_noise: float = 0.05  # rad, on the nominal legs at reset
    settle_s: float = 2.0  # tracking errors are averaged after this (paper Sec. IV-C)

    def validate(self, key: str) -> None:
        """Range checks before any env starts: an episode must last, and outlast its settling."""
        ranges.positive(f"{key}.episode_s", self.episode_s)
        ranges.between(f"{key}.settle_s", self.settle_s, 0.0, self.episode_s, high_open=True)
        ranges.positive(f"{key}.action_scale", self.action_scale)
        ranges.positive(f"{key}.action_clip", self.action_clip)
        ranges.non_negative(f"{key}.init_joint_noise", self.init_joint_noise)


def leg_targets(action, nominal_legs, cfg: LLCEnvConfig):
    """Leg PD targets of LLC actions, nominal + scale·clip(a) (Sec. III-C.1), of NumPy arrays or
    torch tensors (``nominal_legs`` of the same kind): one formula for the env and the exported
    LLC graph (pake/deploy/export.py), which traces it."""
    return nominal_legs + cfg.action_scale * action.clip(-cfg.action_clip, cfg.action_clip)


class _Episodes:
    """Per-env running sums of one episode each (reward, terms, power, settled tracking errors)."""

    def __init__(self, n: int, n_terms: int, n_errors: int):
        self.reward = np.zeros(n)
        self.power = np.zeros(n)
        self.errors = np.zeros((n, n_errors))
        self.n_err = np.zeros(n, dtype=np.int64)
        self.terms = np.zeros((n, n_terms))  # weighted reward terms, in Reward.names order
        self.arm_contact = np.zeros(n, dtype=bool)  # the arm touched the body in this episode
        self.vel_xy_error = np.zeros((n, 2))  # Σ (v_xy − v*_xy) in H over the settled steps

    def reset(self, j: int) -> None:
        self.reward[j] = self.power[j] = 0.0
        self.errors[j] = 0.0
        self.n_err[j] = 0
        self.terms[j] = 0.0
        self.arm_contact[j] = False
        self.vel_xy_error[j] = 0.0


class LLCEnv(gym.Env):
    """``num_envs`` robots in their own PyBullet worlds; dict observations {actor, critic}."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    ERRORS: tuple[str, ...] = ERROR_NAMES  # what tracking_errors() returns, column by column
    EPISODE_KEY = "llc_episode"  # the info key of a finished episode's summary

    def __init__(self, spec: RobotSpec, cfg: LLCEnvConfig, render_mode: str | None = None, num_envs: int = 1):
        self.robot, self.cfg, self.render_mode, self.num_envs = spec, cfg, render_mode, num_envs
        n = num_envs
        if cfg.world.gui and n > 1:
            raise ValueError(f"world.gui: PyBullet opens one GUI window per process, not {n}")
        self.worlds = [SimWorld(spec, cfg.world) for _ in range(n)]
        self.sampler = CommandSampler(spec, cfg.commands)
        self.reward = Reward(cfg.rewards)
        self.n_legs, self.n_arm = len(spec.legs), len(spec.arm)
        n_joints, n_feet = len(spec.actuated), len(spec.feet)
        self.obs = ObservationBuilder(cfg.obs, self.n_legs, self.n_arm, self.n_legs, n_feet, batch=(n,))
        self.feet = FeetTimers(n_feet, batch=(n,))
        self.state = RobotState.zeros(n, n_joints, n_feet)  # each world writes its row every step
        self.cmd = Commands.batch(n, self.n_arm)
        self.max_steps = int(round(cfg.episode_s / cfg.world.control_dt))
        self.settle_steps = int(round(cfg.settle_s / cfg.world.control_dt))
        self.lambda_c = cfg.curriculum.initial  # curriculum factor λ_c (paper Sec. III-C.2)
        n_actor = sum(k for _, k in self.obs.layout("actor"))
        n_critic = sum(k for _, k in self.obs.layout("critic"))
        self.observation_space = gym.spaces.Dict(
            {
                "actor": gym.spaces.Box(-np.inf, np.inf, (n_actor,), np.float32),
                "critic": gym.spaces.Box(-np.inf, np.inf, (n_critic,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-cfg.action_clip, cfg.action_clip, (self.n_legs,), np.float32)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.noise_scale = np.ones(n)
        self.q_nominal = np.zeros((n, n_joints))
        self.q_target = np.zeros((n, n_joints))
        self.actions = np.zeros((n, cfg.obs.action_history, self.n_legs))
        self.steps = np.zeros(n, dtype=np.int64)
        self.motions: list[ReferenceMotion | None] = [None] * n  # a moving episode's reference, else None
        self.episodes = _Episodes(n, len(self.reward.names), len(self.ERRORS))
        self._context_now: StepContext | None = None  # set by every reset_env and step_batch

    # ---- curriculum -----------------------------------------------------------------
    def set_curriculum(self, factor: float) -> None:
        """λ_c, set by the trainer each PPO iteration; takes effect from the next episode's commands."""
        self.lambda_c = float(factor)

    # ---- one env (gymnasium API, num_envs = 1) ----------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        one_env_only(self, "reset")
        super().reset(seed=seed)
        self.rngs[0] = self.np_random
        return self.reset_env(0, options=options)

    def step(self, action: np.ndarray):
        one_env_only(self, "step")
        obs, reward, terminated, truncated, infos = self.step_batch(np.asarray(action)[None])
        return {k: v[0] for k, v in obs.items()}, float(reward[0]), bool(terminated[0]), bool(truncated[0]), infos[0]

    def observation(self) -> dict[str, np.ndarray]:
        """Env 0's current observation (e.g. after :meth:`set_reference`)."""
        return {k: v[0] for k, v in self.observation_batch().items()}

    @property
    def context(self) -> StepContext:
        """The batch's current step: that of the last :meth:`reset_env` or :meth:`step_batch`."""
        if self._context_now is None:
            raise RuntimeError(f"{type(self).__name__}: no step yet; reset the env first")
        return self._context_now

    @property
    def ctx(self) -> StepContext:
        """Env 0's current step (views into the batch): for plots, metrics and overlays."""
        return self.context.row(0)

    @property
    def t(self) -> int:
        """Control steps since env 0's reset."""
        return int(self.steps[0])

    @property
    def world(self) -> SimWorld:
        """Env 0's world (rendering, GUI)."""
        return self.worlds[0]

    def set_reference(self, reference: np.ndarray, ee_pose: np.ndarray | None = None, j: int | np.ndarray = 0) -> None:
        """Replace the partial reference (torso command + arm targets) of env ``j`` (or of the
        envs in the index array ``j``, one row of ``reference`` each) mid-episode, and the EE
        target (x, y, z, qw, qx, qy, qz in H) — how the HLC drives the LLC (Sec. III-D). The
        newest observation is refreshed so the LLC acts on the new reference."""
        reference = np.asarray(reference, dtype=np.float64)
        self.cmd.base[j] = reference[..., :N_TORSO]
        self.cmd.arm[j] = reference[..., N_TORSO:]
        self.q_target[j, self.n_legs :] = self.cmd.arm[j]
        self.q_nominal[j, self.n_legs :] = self.cmd.arm[j]
        if ee_pose is not None:
            ee_pose = np.asarray(ee_pose, dtype=np.float64)
            self.cmd.ee_pos[j] = ee_pose[..., :3]
            self.cmd.ee_rot[j] = quat_wxyz_to_matrix(ee_pose[..., 3:])
        self.obs.refresh_command(self.context)

    # ---- the batch --------------------------------------------------------------------
    def reset_env(self, j: int, seed: int | None = None, options: dict | None = None):
        """Start a new episode in env ``j`` (reseeding its generator if ``seed`` is given; options:
        ``commands``, a :class:`Commands`, and with them ``motion``, a :class:`ReferenceMotion`
        starting from their reference); returns env ``j``'s observation and an info dict."""
        rng = env_generator(self.rngs, j, seed)
        given = (options or {}).get("commands")
        if given:
            cmd = copy.deepcopy(given)
            # Given commands are held unless a motion comes with them (eval-llc --moving-prob); the
            # system env sets its references from outside.
            self.motions[j] = (options or {}).get("motion")
        else:
            u = range_growth(self.cfg.curriculum, self.lambda_c)
            cmd = self.sampler.sample(rng, u)
            self.motions[j] = self.sampler.motion(rng, u, cmd, self.max_steps, self.cfg.world.control_dt)
        rand = sample_randomization(rng, self.cfg.randomization, len(self.robot.actuated))
        world = self.worlds[j]
        world.set_ground_friction(rand.ground_friction)
        world.set_joint_friction(rand.joint_friction)
        self.noise_scale[j] = rand.obs_noise_scale
        legs = self.robot.nominal_legs + rng.normal(0.0, self.cfg.init_joint_noise, self.n_legs)
        self.cmd.put(j, cmd)
        self.q_nominal[j] = np.concatenate((self.robot.nominal_legs, cmd.arm))
        yaw = rng.uniform(-np.pi, np.pi)
        quat = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        world.reset(np.array([0.0, 0.0, self.robot.nominal_base_height]), quat, np.concatenate((legs, cmd.arm)))
        self.q_target[j] = self.q_nominal[j]
        world.state_into(self.state, j)
        self.feet.reset(self.state.foot_contact[j], j)
        self.actions[j] = 0.0
        self._context_now = ctx = self._context(self.state.qd)
        self.obs.reset(ctx, rng, self.noise_scale[j], j)
        self.steps[j] = 0
        self.episodes.reset(j)
        return {k: v[j] for k, v in self.observation_batch().items()}, {}

    def step_batch(self, actions: np.ndarray):
        """Step every env with ``actions`` (num_envs, action dim): batched observations, rewards,
        terminated, truncated and one info dict per env (:attr:`EPISODE_KEY` when its episode ends;
        envs are not reset here)."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -self.cfg.action_clip, self.cfg.action_clip)
        self._set_joint_targets(a)
        qd_prev = self.state.qd.copy()
        for j, world in enumerate(self.worlds):
            power = world.step(self.q_target[j], self._arm_gravity_ff(world))
            world.state_into(self.state, j, power)
        self.feet.update(self.state.foot_contact, self.cfg.world.control_dt)
        self.actions[:, 1:] = self.actions[:, :-1]
        self.actions[:, 0] = a
        self.steps += 1
        self._commands_now()
        self._context_now = ctx = self._context(qd_prev)
        self.obs.update(ctx, a, self.rngs, self.noise_scale)
        reward, terms = self.reward.weighted(ctx)
        terminated = fallen(ctx, self.cfg.terminations)
        truncated = (self.steps >= self.max_steps) & ~terminated
        self._record(reward, terms)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for j in map(int, np.flatnonzero(terminated | truncated)):
            infos[j][self.EPISODE_KEY] = self._episode_summary(j, bool(terminated[j]))
        self._move_references(np.flatnonzero(~(terminated | truncated)))
        return self.observation_batch(), reward, terminated, truncated, infos

    def _move_references(self, rows: np.ndarray) -> None:
        """The next step's reference of these envs' moving episodes (the system env sets its
        own the same way, after the step: :meth:`set_reference`)."""
        moving = [j for j in rows if self.motions[j] is not None]
        if moving:
            ref, pose = zip(*(self.motions[j].at(self.steps[j]) for j in moving))
            self.set_reference(np.stack(ref), np.stack(pose), np.array(moving))

    # ---- what a subclass changes (pake/umi/env.py) ----------------------------------------
    def _set_joint_targets(self, a: np.ndarray) -> None:
        """The policy's actions as PD targets: the LLC moves the legs, the arm follows its reference."""
        self.q_target[:, : self.n_legs] = leg_targets(a, self.robot.nominal_legs, self.cfg)

    def _commands_now(self) -> None:
        """The commands of the step just taken (the LLC's hold for the whole episode)."""

    # ---- internals --------------------------------------------------------------------
    def _context(self, qd_prev: np.ndarray) -> StepContext:
        return build_context(
            self.state,
            self.cmd,
            dt=self.cfg.world.control_dt,
            lambda_c=self.lambda_c,
            actions=self.actions,
            qd_prev=qd_prev,
            q_nominal=self.q_nominal,
            feet=self.feet,
        )

    def _arm_gravity_ff(self, world: SimWorld) -> np.ndarray | None:
        if not self.robot.arm_gravity_compensation:
            return None
        ff = np.zeros(len(self.robot.actuated))
        ff[self.n_legs :] = world.gravity_torques()[self.n_legs :]
        return ff

    def observation_batch(self) -> dict[str, np.ndarray]:
        """Every env's current observation, (num_envs, …) arrays."""
        return {"actor": self.obs.actor(), "critic": self.obs.critic()}

    def critic_slice(self, name: str) -> tuple[int, int]:
        """(start, stop) of block ``name`` in the critic's observation (what a state estimator
        regresses, :mod:`pake.rl.estimator`); callable through a vector env's ``env_method``."""
        return self.obs.block_slice(name, "critic")

    def velocity_error(self) -> np.ndarray:
        """(num_envs, 2): v_xy − v*_xy in H at the current step."""
        c = self.context
        return c.lin_vel_h[:, :2] - c.cmd.vel[:, :2]

    def tracking_errors(self) -> np.ndarray:
        """(num_envs, 7): planar velocity, yaw rate, height, roll, pitch errors of the current step,
        then the EE position and orientation errors against the reference's FK (docs/design.md)."""
        c = self.context
        out = np.empty((self.num_envs, len(ERROR_NAMES)))
        dv = self.velocity_error()
        out[:, 0] = np.sqrt(np.vecdot(dv, dv))
        out[:, 1] = np.abs(c.ang_vel_h[:, 2] - c.cmd.vel[:, 2])
        out[:, 2:5] = np.abs(c.torso - c.cmd.base)
        out[:, 5] = position_error(c.ee_pos_h, c.cmd.ee_pos)
        out[:, 6] = orientation_error(c.ee_rot_h, c.cmd.ee_rot)
        return out

    def _record(self, reward: np.ndarray, terms: np.ndarray) -> None:
        ep = self.episodes
        ep.reward += reward
        ep.terms += terms.T
        ep.power += self.state.power
        ep.arm_contact |= self.state.arm_contact
        settled = self.steps > self.settle_steps
        if settled.any():
            ep.errors += np.where(settled[:, None], self.tracking_errors(), 0.0)
            ep.n_err += settled
            ep.vel_xy_error += np.where(settled[:, None], self.velocity_error(), 0.0)

    def _episode_summary(self, j: int, fell: bool) -> dict:
        """Env ``j``'s finished episode: reward, length, per-step terms and power, the tracking
        errors after settling (NaN if it ended before), arm–body contact, the curriculum."""
        ep, t = self.episodes, int(self.steps[j])
        n = max(t, 1)
        errs = ep.errors[j] / ep.n_err[j] if ep.n_err[j] else np.full(len(self.ERRORS), np.nan)
        # The planar velocity error's steady part, ‖mean(v_xy − v*_xy)‖: a drift the policy does
        # not correct (its actor does not observe the base velocity), as against oscillation.
        drift = float(np.linalg.norm(ep.vel_xy_error[j] / ep.n_err[j])) if ep.n_err[j] else float("nan")
        return {
            "reward": float(ep.reward[j]),
            "length": t,
            "fell": fell,
            "terms": {k: float(v) / n for k, v in zip(self.reward.names, ep.terms[j])},
            "errors": dict(zip(self.ERRORS, errs.tolist())),
            "vel_xy_drift": drift,
            **self._more_errors(j, n),
            "power": float(ep.power[j]) / n,
            "arm_contact": bool(ep.arm_contact[j]),
            "curriculum": self._curriculum_value(),
        }

    def _more_errors(self, j: int, steps: int) -> dict:
        """Further error summaries of a subclass's episodes (none here)."""
        return {}

    def _curriculum_value(self) -> float:
        return self.lambda_c

    def render(self):
        from pake.sim.render import render_frame

        return render_frame(self.world, self.ctx)

    def close(self) -> None:
        for world in self.worlds:
            world.close()
