"""The LLC environment (paper Sec. III-C): track a velocity command and a torso command while
the arm holds its partial-reference joints.

Composition only: physics is :class:`pake.sim.world.SimWorld`; commands, observations, rewards,
terminations and randomisation are the terms in ``pake.mdp``. The policy outputs offsets from the
nominal leg joints for the 12 leg actuators (Sec. III-C.1); the arm's PD targets are the partial
reference's arm joints, with gravity compensation.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from pake.mdp.commands import CommandRanges, Commands, CommandSampler
from pake.mdp.context import FeetTimers, StepContext, build_context
from pake.mdp.curriculum import CurriculumConfig, progress
from pake.mdp.frames import quat_wxyz_to_matrix
from pake.mdp.observations import ObservationBuilder, ObservationConfig
from pake.mdp.randomization import EpisodeRandomization, RandomizationConfig, sample_randomization
from pake.mdp.rewards import Reward, RewardConfig
from pake.mdp.terminations import TerminationConfig, fallen
from pake.robot import RobotSpec
from pake.sim.world import SimWorld, WorldConfig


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


class LLCEnv(gym.Env):
    """One robot in one PyBullet world; a gymnasium env with dict observations {actor, critic}."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, spec: RobotSpec, cfg: LLCEnvConfig, render_mode: str | None = None):
        self.robot, self.cfg, self.render_mode = spec, cfg, render_mode
        self.world = SimWorld(spec, cfg.world, cfg.terminations.fall_contact_links)
        self.sampler = CommandSampler(spec, cfg.commands)
        self.reward = Reward(cfg.rewards)
        self.n_legs, self.n_arm = len(spec.legs), len(spec.arm)
        self.obs = ObservationBuilder(cfg.obs, self.n_legs, self.n_arm, self.n_legs, len(spec.feet))
        self.feet = FeetTimers(len(spec.feet))
        self.max_steps = int(round(cfg.episode_s / cfg.world.control_dt))
        self.settle_steps = int(round(cfg.settle_s / cfg.world.control_dt))
        self.lam = cfg.curriculum.initial
        n_actor = sum(n for _, n in self.obs.layout("actor"))
        n_critic = sum(n for _, n in self.obs.layout("critic"))
        self.observation_space = gym.spaces.Dict(
            {
                "actor": gym.spaces.Box(-np.inf, np.inf, (n_actor,), np.float32),
                "critic": gym.spaces.Box(-np.inf, np.inf, (n_critic,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-cfg.action_clip, cfg.action_clip, (self.n_legs,), np.float32)
        self.cmd: Commands | None = None
        self.rand: EpisodeRandomization | None = None
        self.ctx: StepContext | None = None
        self.t = 0

    # ---- curriculum -----------------------------------------------------------------
    def set_curriculum(self, factor: float) -> None:
        """λ_c, set by the trainer each PPO iteration; takes effect from the next episode's commands."""
        self.lam = float(factor)

    # ---- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        options = options or {}
        given = options.get("commands")
        self.cmd = copy.deepcopy(given) if given else self.sampler.sample(rng, progress(self.cfg.curriculum, self.lam))
        self.rand = sample_randomization(rng, self.cfg.randomization, len(self.robot.actuated))
        self.world.set_ground_friction(self.rand.ground_friction)
        self.world.set_joint_friction(self.rand.joint_friction)
        legs = self.robot.nominal_legs + rng.normal(0.0, self.cfg.init_joint_noise, self.n_legs)
        self.q_nominal = np.concatenate((self.robot.nominal_legs, self.cmd.arm))
        yaw = rng.uniform(-np.pi, np.pi)
        quat = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        self.world.reset(
            np.array([0.0, 0.0, self.robot.nominal_base_height]), quat, np.concatenate((legs, self.cmd.arm))
        )
        self.q_target = np.concatenate((self.robot.nominal_legs, self.cmd.arm))
        state = self.world.state()
        self.feet.reset(state.foot_contact)
        self.actions = np.zeros((self.cfg.obs.action_history, self.n_legs))
        self.ctx = self._context(state, state.qd)
        self.obs.reset(self.ctx, rng, self.rand.obs_noise_scale)
        self.t = 0
        self.episode = {"reward": 0.0, "terms": {}, "errors": np.zeros(5), "n_err": 0, "power": 0.0}
        return self._observation(), {}

    def set_reference(self, reference: np.ndarray, ee_pose: np.ndarray | None = None) -> None:
        """Replace the partial reference (torso command + arm targets) mid-episode, and the EE
        target (x, y, z, qw, qx, qy, qz in H) — how the HLC drives the LLC (Sec. III-D). The
        newest observation is refreshed so the LLC acts on the new reference."""
        self.cmd.base = np.asarray(reference[:3], dtype=np.float64)
        self.cmd.arm = np.asarray(reference[3:], dtype=np.float64)
        self.q_target[self.n_legs :] = self.cmd.arm
        self.q_nominal[self.n_legs :] = self.cmd.arm
        if ee_pose is not None:
            self.cmd.ee_pos = np.asarray(ee_pose[:3], dtype=np.float64)
            self.cmd.ee_rot = quat_wxyz_to_matrix(np.asarray(ee_pose[3:], dtype=np.float64))
        self.obs.refresh_command(self.ctx)

    def observation(self) -> dict[str, np.ndarray]:
        """The current observation (e.g. after :meth:`set_reference`)."""
        return self._observation()

    def step(self, action: np.ndarray):
        a = np.clip(np.asarray(action, dtype=np.float64), -self.cfg.action_clip, self.cfg.action_clip)
        self.q_target[: self.n_legs] = self.robot.nominal_legs + self.cfg.action_scale * a
        tau_ff = self._arm_gravity_ff()
        qd_prev = self.ctx.state.qd
        power = self.world.step(self.q_target, tau_ff)
        state = self.world.state(power)
        self.feet.update(state.foot_contact, self.cfg.world.control_dt)
        self.actions[1:] = self.actions[:-1]
        self.actions[0] = a
        self.ctx = self._context(state, qd_prev)
        self.obs.update(self.ctx, a, self.np_random, self.rand.obs_noise_scale)
        reward, parts = self.reward(self.ctx)
        self.t += 1
        terminated = fallen(self.ctx, self.cfg.terminations)
        truncated = self.t >= self.max_steps and not terminated
        self._record(reward, parts, power)
        info = {}
        if terminated or truncated:
            info["llc_episode"] = self._episode_summary(terminated)
        return self._observation(), reward, terminated, truncated, info

    # ---- internals --------------------------------------------------------------------
    def _context(self, state, qd_prev) -> StepContext:
        return build_context(
            state,
            self.cmd,
            dt=self.cfg.world.control_dt,
            lam=self.lam,
            actions=self.actions,
            qd_prev=qd_prev,
            q_nominal=self.q_nominal,
            feet=self.feet,
        )

    def _arm_gravity_ff(self) -> np.ndarray | None:
        if not self.robot.arm_gravity_compensation:
            return None
        ff = np.zeros(len(self.robot.actuated))
        ff[self.n_legs :] = self.world.gravity_torques()[self.n_legs :]
        return ff

    def _observation(self) -> dict[str, np.ndarray]:
        return {"actor": self.obs.actor(), "critic": self.obs.critic()}

    def tracking_errors(self) -> np.ndarray:
        """(planar velocity, yaw rate, height, roll, pitch) errors of the current step (DESIGN.md §5)."""
        c = self.ctx
        return np.array(
            [
                float(np.linalg.norm(c.lin_vel_h[:2] - c.cmd.vel[:2])),
                abs(c.ang_vel_h[2] - c.cmd.vel[2]),
                abs(c.height - c.cmd.base[0]),
                abs(c.roll - c.cmd.base[1]),
                abs(c.pitch - c.cmd.base[2]),
            ]
        )

    def _record(self, reward: float, parts: dict[str, float], power: float) -> None:
        ep = self.episode
        ep["reward"] += reward
        for k, v in parts.items():
            ep["terms"][k] = ep["terms"].get(k, 0.0) + v
        ep["power"] += power
        if self.t > self.settle_steps:
            ep["errors"] += self.tracking_errors()
            ep["n_err"] += 1

    def _episode_summary(self, fell: bool) -> dict:
        ep, n = self.episode, max(self.t, 1)
        errs = ep["errors"] / ep["n_err"] if ep["n_err"] else np.full(5, np.nan)
        return {
            "reward": ep["reward"],
            "length": self.t,
            "fell": fell,
            "terms": {k: v / n for k, v in ep["terms"].items()},
            "errors": dict(zip(("vel_xy", "yaw_rate", "height", "roll", "pitch"), errs.tolist())),
            "power": ep["power"] / n,
            "curriculum": self.lam,
        }

    def render(self):
        from pake.sim.render import render_frame

        return render_frame(self.world, self.ctx)

    def close(self) -> None:
        self.world.close()
