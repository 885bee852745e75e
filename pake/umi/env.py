"""The UMI environment: one policy on all 18 joints tracks an EE trajectory in H, no velocity
command (Umi-on-Legs, Ha et al. 2024; docs/baselines.md).

A subclass of :class:`pake.llc.env.LLCEnv`: its worlds, PD and torque machinery (legs' PD gains,
the arm's PD with gravity compensation), randomisation, terminations, step context and episode
records are the LLC's. What differs:

- **actions**: 18 offsets from the nominal joints (legs and arm), q* = q⁰ + scale · clip(a);
- **targets**: a random rational Bézier trajectory per episode (:func:`pake.hlc.bezier.
  sample_trajectory`, in H), or the reset's ``trajectory`` option; the target of each step is its
  pose at the step's time, tabulated at the reset on the control grid;
- **observations**: :class:`pake.umi.observations.UmiObservations`;
- **reward**: :class:`pake.umi.rewards.UmiRewardConfig`, its σ set by the curriculum level
  (:meth:`set_curriculum`, the trainer's level); λ_c stays 1.

Episode summaries (``info["umi_episode"]``) hold the EE errors after settling (``errors``) and
over every step (``errors_all``), and the σ level as ``curriculum``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import cast

import gymnasium as gym
import numpy as np

from pake import ranges
from pake.eval.metrics import orientation_error, position_error
from pake.hlc.bezier import WEIGHT_RANGE, RationalBezier, sample_trajectory
from pake.hlc.schedule import PoseTrajectory
from pake.llc.env import LLCEnv, LLCEnvConfig, env_generator
from pake.mdp.commands import Commands
from pake.mdp.frames import quat_wxyz_to_matrix
from pake.mdp.observations import ObservationConfig
from pake.mdp.randomization import RandomizationConfig
from pake.mdp.rewards import Reward, RewardConfig
from pake.mdp.terminations import TerminationConfig
from pake.robot import RobotSpec
from pake.sim.world import WorldConfig
from pake.umi.curriculum import SigmaCurriculum, sigmas, top_level
from pake.umi.observations import UmiObservations, relative_targets, target_steps
from pake.umi.rewards import UmiRewardConfig

EPISODE_KEY = "umi_episode"  # the info key of a finished episode's summary
EE_ERRORS = ("ee_pos", "ee_ori")  # what UMI tracks (docs/design.md's metrics)
# Umi-on-Legs, Ha et al. 2024 (released config): 0.25 rad per unit action on all 18 joints (the
# LLC's leg scale too).
UMI_ACTION_SCALE = 0.25


@dataclass
class UmiEnvConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    rewards: UmiRewardConfig = field(default_factory=UmiRewardConfig)
    sigma: SigmaCurriculum = field(default_factory=SigmaCurriculum)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    episode_s: float = 10.0  # the LLC's; each episode's Bézier trajectory lasts this long
    settle_s: float = 2.0  # tracking errors are averaged after this (paper Sec. IV-C)
    action_scale: float = UMI_ACTION_SCALE
    action_clip: float = 4.0  # |a| bound, the LLC's
    init_joint_noise: float = 0.05  # rad, on the nominal legs at reset (the LLC's)
    bezier_weights: tuple[float, float] = WEIGHT_RANGE  # the HLC's trajectories (Sec. III-D.2)

    def validate(self, key: str) -> None:
        self.llc_view().validate(key)  # timing, action scale and clip, joint noise: the LLC's checks
        low, high = self.bezier_weights
        ranges.positive(f"{key}.bezier_weights[0]", low)
        ranges.between(f"{key}.bezier_weights[1]", high, low)
        ranges.positive(f"{key}.rewards.sigma_pos", self.rewards.sigma_pos)
        ranges.positive(f"{key}.rewards.sigma_orn", self.rewards.sigma_orn)

    def llc_view(self) -> LLCEnvConfig:
        """The LLC env config sharing this one's world, observations, terminations, randomisation,
        timing and actions: what the LLC machinery underneath runs on."""
        return LLCEnvConfig(
            world=self.world,
            obs=self.obs,
            terminations=self.terminations,
            randomization=self.randomization,
            episode_s=self.episode_s,
            action_scale=self.action_scale,
            action_clip=self.action_clip,
            init_joint_noise=self.init_joint_noise,
            settle_s=self.settle_s,
        )


def reward_at(cfg: UmiEnvConfig, level: int) -> Reward:
    """The reward at σ-curriculum ``level``. :class:`Reward` reads any config of ``term`` fields."""
    sigma_pos, sigma_orn = sigmas(cfg.sigma, (cfg.rewards.sigma_pos, cfg.rewards.sigma_orn), level)
    rewards = dataclasses.replace(cfg.rewards, sigma_pos=sigma_pos, sigma_orn=sigma_orn)
    return Reward(cast(RewardConfig, rewards))


def pose_table(traj: PoseTrajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A trajectory's positions (T, 3) and rotations (T, 3, 3) at ``times``: one call for a Bézier
    curve, one per time for any other ``pose(t)``."""
    if isinstance(traj, RationalBezier):
        poses = traj.pose(times)
    else:
        poses = np.stack([np.asarray(traj.pose(float(t)), dtype=float) for t in times])
    return poses[:, :3], quat_wxyz_to_matrix(poses[:, 3:])


class UmiEnv(LLCEnv):
    """``num_envs`` robots in their own PyBullet worlds, one UMI policy acting on all joints."""

    ERRORS = EE_ERRORS
    EPISODE_KEY = EPISODE_KEY

    def __init__(self, spec: RobotSpec, cfg: UmiEnvConfig, render_mode: str | None = None, num_envs: int = 1):
        super().__init__(spec, cfg.llc_view(), render_mode, num_envs)
        self.umi, n = cfg, num_envs
        n_joints = len(spec.actuated)
        self.lambda_c = 1.0  # the LLC's penalties at full weight: UMI has no command curriculum
        self.sigma_level = 0
        self.reward = reward_at(cfg, 0)
        self.obs = UmiObservations(cfg.obs, self.n_legs, self.n_arm, len(spec.feet), self.relative_targets, (n,))
        self.observation_space = gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, (sum(s for _, s in self.obs.layout(k)),), np.float32)
             for k in ("actor", "critic")}
        )  # fmt: skip
        self.action_space = gym.spaces.Box(-cfg.action_clip, cfg.action_clip, (n_joints,), np.float32)
        self.actions = np.zeros((n, cfg.obs.action_history, n_joints))
        self.episodes.terms = np.zeros((n, len(self.reward.names)))
        self.err_all = np.zeros((n, len(EE_ERRORS)))  # EE errors summed over every step
        self.steps_ahead = target_steps(cfg.world.control_dt)
        self.horizon = self.max_steps + int(self.steps_ahead[-1]) + 1  # the table's control steps
        self.target_pos = np.zeros((n, self.horizon, 3))
        self.target_rot = np.tile(np.eye(3), (n, self.horizon, 1, 1))
        self.trajs: list[PoseTrajectory | None] = [None] * n

    # ---- curriculum -----------------------------------------------------------------
    def set_curriculum(self, factor: float) -> None:
        """The σ-curriculum level (the trainer's level, as a float); takes effect at once."""
        level = min(max(int(factor), 0), top_level(self.umi.sigma))
        if level != self.sigma_level:
            self.sigma_level = level
            self.reward = reward_at(self.umi, level)

    # ---- the batch --------------------------------------------------------------------
    def reset_env(self, j: int, seed: int | None = None, options: dict | None = None):
        """A new episode in env ``j``. Options: ``trajectory`` (anything with ``pose(t)``: x, y, z,
        qw, qx, qy, qz in H), else a random Bézier curve; any other option (``velocity``) is
        ignored: UMI has no velocity command."""
        rng = env_generator(self.rngs, j, seed)
        traj = (options or {}).get("trajectory") or sample_trajectory(
            self.sampler.chain, self.robot, rng, self.cfg.episode_s, self.umi.bezier_weights
        )
        self.trajs[j] = traj
        self.target_pos[j], self.target_rot[j] = pose_table(traj, np.arange(self.horizon) * self.cfg.world.control_dt)
        self.err_all[j] = 0.0
        start = Commands(
            vel=np.zeros(3),
            base=np.array([self.robot.nominal_base_height, 0.0, 0.0]),
            arm=self.robot.nominal_arm.copy(),  # the arm starts (and its actions are offsets) at home
            ee_pos=self.target_pos[j, 0],
            ee_rot=self.target_rot[j, 0],
            standing=True,
        )
        return super().reset_env(j, options={"commands": start})

    # ---- the LLC env's step with all 18 joints acting and a target per step ------------------
    def _set_joint_targets(self, a: np.ndarray) -> None:
        """One end-to-end policy: every joint's PD target is the nominal posture plus its action."""
        self.q_target[:] = self.q_nominal + self.cfg.action_scale * a

    def _commands_now(self) -> None:
        """Each env's target at its current step becomes its EE command (what the reward reads)."""
        k = np.minimum(self.steps, self.horizon - 1)
        rows = np.arange(self.num_envs)
        self.cmd.ee_pos[:] = self.target_pos[rows, k]
        self.cmd.ee_rot[:] = self.target_rot[rows, k]

    def _record(self, reward: np.ndarray, terms: np.ndarray) -> None:
        self.err_all += self.tracking_errors()
        super()._record(reward, terms)

    # ---- targets and errors -------------------------------------------------------------
    def relative_targets(self) -> np.ndarray:
        """(num_envs, K, 9): the targets of :data:`pake.umi.observations.TARGET_TIMES` ahead of
        each env's current step, relative to its current EE pose (the actor's target block)."""
        c = self.context
        k = np.minimum(self.steps[:, None] + self.steps_ahead[None, :], self.horizon - 1)
        rows = np.arange(self.num_envs)[:, None]
        return relative_targets(c.ee_pos_h, c.ee_rot_h, self.target_pos[rows, k], self.target_rot[rows, k])

    def tracking_errors(self) -> np.ndarray:
        """(num_envs, 2): EE position and orientation errors of the current step, in H."""
        c = self.context
        return np.stack((position_error(c.ee_pos_h, c.cmd.ee_pos), orientation_error(c.ee_rot_h, c.cmd.ee_rot)), -1)

    def _more_errors(self, j: int, steps: int) -> dict:
        """UMI's EE errors over every step besides those after settling (``errors``)."""
        return {"errors_all": dict(zip(EE_ERRORS, (self.err_all[j] / steps).tolist()))}

    def _curriculum_value(self) -> float:
        return self.sigma_level  # the σ level
