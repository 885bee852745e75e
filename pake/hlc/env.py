"""The whole system as an environment (paper Sec. III-D): HLC → KNF → partial reference → LLC.

Every HLC step: the action a ∈ R^12 becomes a latent z = λ·tanh(a) (Eq. 1, λ = latent scale),
the KNF decodes (z, current EE target) into a partial reference, whose (h, roll, pitch) become the
LLC's torso command and whose arm joints become the arm's PD targets; the LLC then acts on the
legs. With ``hlc_prior="search"`` (not the paper's) the HLC's latent is a residual on the latent
search's: z = clip(z_search + λ·tanh(a), ±λ), so an HLC whose actions are 0 is the search. The
same env trains either side: ``learner="hlc"`` (the LLC is a frozen policy inside) or
``learner="llc"`` (fine-tuning, with the HLC frozen inside). Without an HLC policy, z = 0 — the
paper's (−)HLC ablation — or, given a latent search (pake/hlc/latent_search.py), its z per target.

HLC rate: the HLC chooses z every ``decimation`` LLC steps (default 2: 50 Hz), while the KNF
decodes (z, target) at the LLC's 100 Hz so the reference follows the moving target. The latent
picks one of the redundant solutions, a slowly varying choice; at 50 Hz the HLC's episodes have
half the decisions, which shortens its credit assignment.

Like :class:`pake.llc.env.LLCEnv`, one env object holds ``num_envs`` systems (one batched LLC
env inside): the KNF decodes, the frozen policies' inference and the LLC's MDP terms run once
per step for all of them (:meth:`SystemEnv.step_batch`, :meth:`SystemEnv.reset_env`); with
``num_envs = 1`` it is a plain gymnasium env.

An episode holds one velocity command and one EE trajectory unless its reset is given a velocity
schedule or a sequence of trajectories (pake/hlc/schedule.py): the case study (Sec. IV-C).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, cast

import gymnasium as gym
import numpy as np
import torch

from pake import ranges
from pake.config import added_field
from pake.eval.metrics import orientation_error, planar_velocity_error, position_error, yaw_rate_error
from pake.hlc.bezier import WEIGHT_RANGE, sample_trajectory
from pake.hlc.latent_search import LatentSearch, LatentSearchConfig, follow, moved
from pake.hlc.schedule import PoseTrajectory, TrajectorySequence, VelocitySchedule
from pake.kinematics import PartialChain
from pake.knf.normalize import POSE_DIM
from pake.knf.onnx_decoder import Decoder, OnnxDecoder
from pake.llc.env import LLCEnv, LLCEnvConfig, env_generator, one_env_only
from pake.mdp.commands import N_TORSO, Commands, lerp_range
from pake.mdp.frames import quat_wxyz_to_matrix
from pake.mdp.rewards import NEG_GAIN
from pake.robot import RobotSpec

LATENT_SCALE = 0.7  # λ_latent_scale (Sec. III-D.1, Eq. 1)


@dataclass
class HLCEnvConfig:
    llc: LLCEnvConfig = field(default_factory=LLCEnvConfig)
    latent_scale: float = LATENT_SCALE
    action_clip: float = 3.0
    decimation: int = 2  # LLC steps per HLC step (100 Hz / 2 = 50 Hz)
    smoothness: float = 20.0  # scale of ‖q_ref,t − q_ref,t−1‖², a penalty in r_neg (Sec. III-D.1)
    # Scale of ‖z − z_prior‖², a penalty in the HLC's r_neg (not the paper's; 0 = off): z_prior
    # (0, or the search's z with hlc_prior="search") is where the HLC starts, and it leaves it
    # only where the task reward pays for it (docs/hlc.md).
    latent_penalty: float = added_field(0.0)
    # Decode-time clearance (not the paper's): a decoded reference whose arm is in the body is
    # moved out of it along the EE pose's null space where the pose allows (pake/knf/clearance.py).
    knf_clearance: bool = added_field(False)
    # How z is chosen where a latent search stands in for the HLC (not the paper's):
    # pake/hlc/latent_search.py, the "Latent search" method and ablation_latent="search".
    latent_search: LatentSearchConfig = added_field(LatentSearchConfig())
    # What an HLC's latent is measured from (not the paper's): "zero", the paper's z = λ·tanh(a),
    # or "search", a residual on the latent search's z for the current EE target (residual policy
    # learning): an untrained HLC then starts where the search stands (docs/hlc.md#an-hlc-on-the-latent-search).
    hlc_prior: Literal["zero", "search"] = added_field("zero")
    bezier_weights: tuple[float, float] = WEIGHT_RANGE

    def validate(self, key: str) -> None:
        """Range checks before any env starts (the LLC env inside checks itself)."""
        ranges.positive(f"{key}.latent_scale", self.latent_scale)
        ranges.positive(f"{key}.action_clip", self.action_clip)
        ranges.at_least(f"{key}.decimation", self.decimation, 1)
        ranges.non_negative(f"{key}.smoothness", self.smoothness)
        ranges.non_negative(f"{key}.latent_penalty", self.latent_penalty)
        low, high = self.bezier_weights
        ranges.positive(f"{key}.bezier_weights[0]", low)
        ranges.between(f"{key}.bezier_weights[1]", high, low)


def latent_from_action(action, cfg: HLCEnvConfig):
    """z = λ·tanh(clip(a)) (Eq. 1) of a NumPy array or a torch tensor: one formula for the system
    env and the exported HLC graph (pake/deploy/export.py), which traces it."""
    xp = torch if isinstance(action, torch.Tensor) else np
    return cfg.latent_scale * xp.tanh(xp.clip(action, -cfg.action_clip, cfg.action_clip))


def env_latent_search(spec: RobotSpec, cfg: HLCEnvConfig, knf) -> LatentSearch:
    """The latent search of an env config (its ``latent_search`` settings, latent scale and the
    KNF's latent size): what every caller that gives a :class:`SystemEnv` a search builds."""
    return LatentSearch(spec, cfg.latent_search, knf.latent_dim, cfg.latent_scale)


def sample_velocity(rng: np.random.Generator, cfg: LLCEnvConfig) -> np.ndarray:
    """Uniform over the maximum ranges, curriculum factors at 1 (Sec. III-D.2)."""
    r = cfg.commands
    return np.array([rng.uniform(*lerp_range(x, 1.0)) for x in (r.vx, r.vy, r.wz)])


class SystemEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        spec: RobotSpec,
        cfg: HLCEnvConfig,
        knf,
        llc_policy=None,
        hlc_policy=None,
        learner: Literal["hlc", "llc"] | None = "hlc",
        num_envs: int = 1,
        fixed_latent: np.ndarray | None = None,
        latent_search: LatentSearch | None = None,
    ):
        """Without an HLC (``hlc_policy`` None, the LLC learning or frozen), z is
        ``fixed_latent`` (0 by default: the (−)HLC; another constant for ``pake latent-headroom``)
        or, given ``latent_search``, the latent it chooses for each env's EE target
        (pake/hlc/latent_search.py). Beside an HLC a search is given exactly when
        ``cfg.hlc_prior`` is "search": the HLC's latent is then a residual on the search's."""
        if learner != "llc" and llc_policy is None:
            raise ValueError("a frozen LLC policy is needed unless the LLC is the learner")
        if cfg.decimation < 1:
            raise ValueError(f"decimation={cfg.decimation}: expected at least 1")
        self.cfg, self.knf, self.learner, self.num_envs = cfg, knf, learner, num_envs
        self._decoder: Decoder | None = None
        self.latent_dim = 0 if knf is None else knf.latent_dim  # a baseline without a KNF (pake/eval/vbc.py)
        self.chain = PartialChain.from_spec(spec)  # random EE targets are FK poses of this chain
        self.llc_policy, self.hlc_policy = llc_policy, hlc_policy
        self.render_mode = None
        self.llc = LLCEnv(spec, cfg.llc, num_envs=num_envs)
        self.llc.set_curriculum(1.0)  # curriculum factors at their maximum (Sec. III-D.2)
        self.robot = spec
        self.observation_space = self.llc.observation_space
        dim = self.latent_dim if learner == "hlc" else self.llc.n_legs  # the LLC acts on the legs
        clip = cfg.action_clip if learner == "hlc" else cfg.llc.action_clip
        self.action_space = gym.spaces.Box(-clip, clip, (dim,), np.float32)
        n = num_envs
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.trajs: list[PoseTrajectory | None] = [None] * n
        self.schedules: list[VelocitySchedule | None] = [None] * n  # None: the episode's command is held
        self.ref_pending = np.zeros((n, spec.ref_dim))  # decoded for the coming LLC step
        self.ref_applied = np.zeros((n, spec.ref_dim))  # acting in the last LLC step
        self.has_applied = np.zeros(n, dtype=bool)  # no smoothness penalty on an episode's first step
        self.z = np.zeros((n, self.latent_dim))
        self.fixed_latent = np.zeros(self.latent_dim) if fixed_latent is None else np.asarray(fixed_latent, float)
        if self.fixed_latent.shape != (self.latent_dim,):
            raise ValueError(f"fixed_latent of shape {self.fixed_latent.shape}: expected ({self.latent_dim},)")
        with_hlc = hlc_policy is not None or learner == "hlc"
        if with_hlc and (latent_search is not None) != (cfg.hlc_prior == "search"):
            raise ValueError(
                "SystemEnv: beside an HLC, a latent search is given exactly when cfg.hlc_prior is 'search' "
                f"(here {cfg.hlc_prior!r}, search {'given' if latent_search is not None else 'not given'})"
            )
        self.latent_search = latent_search
        self.z_prior = np.zeros((n, self.latent_dim))  # the search's low-passed z: an HLC's residual is added to it
        self._searched_pose = np.full((n, POSE_DIM), np.nan, np.float32)  # each env's last searched target
        self._searched_z = np.zeros((n, self.latent_dim))
        # The inputs of each env's last decode as the decoder sees them (float32; NaN: none yet,
        # never equal to an input), and its output.
        self._decoded_z = np.full((n, self.latent_dim), np.nan, np.float32)
        self._decoded_pose = np.full((n, POSE_DIM), np.nan, np.float32)
        self._decoded_ref = np.zeros((n, spec.ref_dim))
        self.err_sum = np.zeros((n, 2 + len(self.ALL_STEP_ERRORS)))  # see _record_errors
        self.err_n = np.zeros(n, dtype=np.int64)

    # ---- one env (gymnasium API, num_envs = 1) ----------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        one_env_only(self, "reset")
        super().reset(seed=seed)
        self.rngs[0] = self.np_random
        return self.reset_env(0, options=options)

    def step(self, action: np.ndarray | None):
        """learner "hlc": one HLC step (``decimation`` LLC steps, the frozen LLC acting);
        learner "llc" or None (evaluation): one LLC step, the frozen HLC (if any) re-choosing z
        every ``decimation`` steps."""
        one_env_only(self, "step")
        obs, r, terminated, truncated, infos = self.step_batch(None if action is None else np.asarray(action)[None])
        return {k: v[0] for k, v in obs.items()}, float(r[0]), bool(terminated[0]), bool(truncated[0]), infos[0]

    # ---- the loop ---------------------------------------------------------------------
    def latent(self, hlc_action: np.ndarray | None) -> np.ndarray:
        """z = λ·tanh(a) (Eq. 1, of one action or a batch); no HLC → z = 0."""
        if hlc_action is None:
            return np.zeros(self.latent_dim)
        return latent_from_action(hlc_action, self.cfg)

    @property
    def decoder(self) -> Decoder:
        """The KNF decode this env runs: in ONNX Runtime (pake/knf/onnx_decoder.py), built on first
        use, since an env is pickled into its worker before it steps and a session cannot be.
        ``pake bench hlc`` sets a :class:`~pake.knf.onnx_decoder.TorchDecoder` to compare."""
        if self._decoder is None:
            self._decoder = OnnxDecoder(self.knf)
        return self._decoder

    @decoder.setter
    def decoder(self, decoder: Decoder) -> None:
        self._decoder = decoder

    def decode(self, z: np.ndarray, pose: np.ndarray) -> np.ndarray:
        return self.decoder(z[None], pose[None], self.cfg.knf_clearance)[0]

    def initial_reference(self, pose: np.ndarray) -> np.ndarray:
        """The partial reference an episode starts from (its arm's initial joints): the decode at
        z = 0. A baseline without a KNF overrides it and :meth:`references` (pake/eval/vbc.py)."""
        return self.decode(np.zeros(self.latent_dim), pose)

    def references(self, rows: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """These envs' partial references for their coming LLC step, towards EE targets ``poses``."""
        # The decoder runs in float32. A row whose latent and EE target round to those of its last
        # decode keeps that reference: the HLC's latent holds for ``decimation`` LLC steps, z = 0
        # (the (−)HLC) for the whole episode, and a fixed EE target for all of it.
        z, poses = self.z[rows].astype(np.float32), np.asarray(poses, np.float32)
        fresh = ~(np.all(self._decoded_z[rows] == z, axis=-1) & np.all(self._decoded_pose[rows] == poses, axis=-1))
        if fresh.any():
            todo = rows[fresh]
            self._decoded_ref[todo] = self.decoder(z[fresh], poses[fresh], self.cfg.knf_clearance)
            self._decoded_z[todo], self._decoded_pose[todo] = z[fresh], poses[fresh]
        return self._decoded_ref[rows].copy()

    def trajectory(self, j: int = 0) -> PoseTrajectory:
        """Env ``j``'s EE target trajectory, drawn (or given) at its reset."""
        traj = self.trajs[j]
        if traj is None:
            raise RuntimeError(f"SystemEnv: env {j} has no trajectory yet; reset it first")
        return traj

    def target_pose(self, j: int = 0) -> np.ndarray:
        return self.trajectory(j).pose(self.llc.steps[j] * self.cfg.llc.world.control_dt)

    def _prepare(self, rows: np.ndarray) -> None:
        """Decode these envs' references for their coming LLC step (current EE target, one
        batched KNF call) and hand them to the LLC, so the next observation already shows them —
        what a frozen LLC and a learning one see."""
        if len(rows) == 0:
            return
        self._schedule_velocity(rows)
        poses = np.stack([self.target_pose(j) for j in rows])
        self.ref_pending[rows] = self.references(rows, poses)
        self.llc.set_reference(self.ref_pending[rows], poses, rows)

    def _schedule_velocity(self, rows: np.ndarray) -> None:
        """The velocity command of the coming LLC step of these envs, for those whose episode has a
        schedule (the standing flag follows it); the others hold their episode's command."""
        standing = cast(np.ndarray, self.llc.cmd.standing)  # a batch's commands: one flag per env
        for j in rows:
            schedule = self.schedules[j]
            if schedule is not None:
                vel = schedule.velocity(self.llc.steps[j] * self.cfg.llc.world.control_dt)
                self.llc.cmd.vel[j] = vel
                standing[j] = np.linalg.norm(vel) < self.cfg.llc.commands.standing_speed

    def _llc_step(self, llc_actions: np.ndarray):
        """One LLC step of every env on its prepared reference; the smoothness penalty (and, for a
        learning HLC, the latent penalty) joins r_neg per step."""
        d = np.where(self.has_applied, np.sum(np.square(self.ref_pending - self.ref_applied), axis=-1), 0.0)
        self.ref_applied[:] = self.ref_pending
        self.has_applied[:] = True
        obs, r, terminated, truncated, infos = self.llc.step_batch(llc_actions)
        self._record_errors()
        neg = self.cfg.smoothness * d
        if self.learner == "hlc" and self.cfg.latent_penalty:  # the LLC, learning, cannot change z
            neg = neg + self.cfg.latent_penalty * np.sum(np.square(self.z - self.z_prior), axis=-1)
        return obs, r * np.exp(-NEG_GAIN * neg), terminated, truncated, infos

    def _choose_latents(self, rows: np.ndarray, obs: dict[str, np.ndarray]) -> None:
        """The frozen HLC re-chooses z for these envs from the batch's observations ``obs`` (one
        batched inference), around the search's z where it has one; no HLC: the latent search's
        choice, else z = ``fixed_latent`` (0 unless given)."""
        if len(rows) == 0:
            return
        self._follow_search(rows)
        if self.hlc_policy is not None:
            self.z[rows] = self._around_prior(rows, self.latent(self.hlc_policy({k: v[rows] for k, v in obs.items()})))
        elif self.latent_search is not None:
            self.z[rows] = self.z_prior[rows]
        else:
            self.z[rows] = self.fixed_latent

    def _follow_search(self, rows: np.ndarray) -> None:
        """One HLC step of the low-pass that takes these envs' ``z_prior`` toward the latent
        search's z for their current EE targets (none: it stays 0)."""
        if self.latent_search is not None:
            dt = self.cfg.decimation * self.cfg.llc.world.control_dt
            tau = self.latent_search.cfg.time_constant
            self.z_prior[rows] = follow(self.z_prior[rows], self._searched(rows), dt, tau)

    def _around_prior(self, rows: np.ndarray, residual: np.ndarray) -> np.ndarray:
        """An HLC's latent for these envs: its own (Eq. 1), or with ``hlc_prior="search"`` that
        residual added to the search's z and clipped into the HLC's range ±λ."""
        if self.latent_search is None:
            return residual
        return np.clip(self.z_prior[rows] + residual, -self.cfg.latent_scale, self.cfg.latent_scale)

    def _searched(self, rows: np.ndarray) -> np.ndarray:
        """The latent search's z for these envs' current EE targets, searched again only where a
        target moved far enough since the env's last search (a fixed target: once per episode)."""
        search = self.latent_search
        assert search is not None
        # In float32, as the decoder sees them: a fixed target's pose(t) moves in its last bits.
        poses = np.stack([self.target_pose(j) for j in rows]).astype(np.float32)
        fresh = moved(self._searched_pose[rows], poses, search.cfg.research_distance, search.cfg.research_angle)
        first = fresh & np.isnan(self._searched_pose[rows, 0])  # this episode's first search
        clear = self.cfg.knf_clearance
        if first.any():
            self._searched_z[rows[first]] = search.choose(self.decoder, poses[first], clear)
        if (again := fresh & ~first).any():
            todo = rows[again]
            self._searched_z[todo] = search.refine(
                self.decoder, poses[again], self._searched_z[todo], self.z_prior[todo], clear
            )
        self._searched_pose[rows[fresh]] = poses[fresh]
        return self._searched_z[rows]

    def reset_env(self, j: int, seed: int | None = None, options: dict | None = None):
        """A new episode in env ``j``; returns env ``j``'s observation and info. Options:
        ``trajectory`` (a :class:`RationalBezier`, or anything with ``pose(t)``) or
        ``trajectories`` (``[(t0, traj0), (t1, traj1), ...]``: introduced one after another, a
        :class:`TrajectorySequence`), else a random Bézier curve; ``velocity`` (the base velocity
        command, held) or ``velocity_schedule`` (a :class:`VelocitySchedule`, asked every LLC
        step), else a random command, held."""
        rng = env_generator(self.rngs, j, seed)
        options = options or {}
        self.trajs[j] = traj = self._episode_trajectory(rng, options)
        vel = self._episode_velocity(rng, j, options)
        pose0 = traj.pose(0.0)
        ref0 = self.initial_reference(pose0)
        standing = bool(np.linalg.norm(vel) < self.cfg.llc.commands.standing_speed)
        cmd = Commands(
            vel=vel,
            base=ref0[:N_TORSO],
            arm=ref0[N_TORSO:],
            ee_pos=pose0[:3],
            ee_rot=quat_wxyz_to_matrix(pose0[3:]),
            standing=standing,
        )
        _, info = self.llc.reset_env(j, seed=int(rng.integers(2**31)), options={"commands": cmd})
        self.has_applied[j] = False
        self.err_sum[j], self.err_n[j] = 0.0, 0
        rows = np.array([j])
        self.z[j] = self.z_prior[j] = 0.0  # an HLC's episode, or a latent search's low-pass, starts at z = 0
        self._searched_pose[j] = np.nan  # each episode searches its own target: none carried over
        if self.learner != "hlc":
            self._choose_latents(rows, self.llc.observation_batch())
        self._prepare(rows)
        return {k: v[j] for k, v in self.llc.observation_batch().items()}, info

    def _episode_trajectory(self, rng: np.random.Generator, options: dict) -> PoseTrajectory:
        if options.get("trajectories") is not None:
            if options.get("trajectory") is not None:
                raise ValueError("SystemEnv.reset: give either the 'trajectory' or the 'trajectories' option")
            return TrajectorySequence.of(options["trajectories"])
        return options.get("trajectory") or sample_trajectory(
            self.chain, self.robot, rng, self.cfg.llc.episode_s, self.cfg.bezier_weights
        )

    def _episode_velocity(self, rng: np.random.Generator, j: int, options: dict) -> np.ndarray:
        """The velocity command at the episode's start; keeps env ``j``'s schedule (or None)."""
        self.schedules[j] = schedule = options.get("velocity_schedule")
        vel = options.get("velocity")
        if schedule is not None:
            if vel is not None:
                raise ValueError("SystemEnv.reset: give either the 'velocity' or the 'velocity_schedule' option")
            return np.asarray(schedule.velocity(0.0), dtype=float)
        return sample_velocity(rng, self.cfg.llc) if vel is None else np.asarray(vel, dtype=float)

    def step_batch(self, actions: np.ndarray | None):
        """:meth:`step` for every env at once: batched observations, rewards, terminated,
        truncated and one info dict per env (``hlc_episode`` when its episode ends; envs are not
        reset here). In an HLC step, an env whose episode ends at an earlier LLC step returns
        that step's results; it is stepped on with the others (results dropped) until the
        caller resets it."""
        n = self.num_envs
        if self.learner == "hlc":
            every = np.arange(n)
            self._follow_search(every)
            self.z[:] = self._around_prior(every, self.latent(actions))
            ended = np.zeros(n, dtype=bool)
            totals = np.zeros(n)
            for k in range(self.cfg.decimation):
                self._prepare(np.arange(n))
                obs, r, term, trunc, step_infos = self._llc_step(self.llc_policy(self.llc.observation_batch()))
                if k == 0:
                    out, terminated, truncated, infos = obs, term, trunc, step_infos
                else:  # envs still running show this step; those that ended keep their last one
                    live = ~ended
                    for key in obs:
                        out[key][live] = obs[key][live]
                    terminated[live], truncated[live] = term[live], trunc[live]
                    infos = [s if lv else i for s, i, lv in zip(step_infos, infos, live)]
                totals[~ended] += r[~ended]
                self._summarize(np.flatnonzero(~ended & (term | trunc)), infos)
                ended |= term | trunc
                if ended.all():
                    break
            return out, totals, terminated, truncated, infos
        if self.learner != "llc":
            llc_actions = self.llc_policy(self.llc.observation_batch())
        elif actions is None:
            raise ValueError("SystemEnv.step_batch: the learning LLC's actions are needed (learner='llc')")
        else:
            llc_actions = actions
        out, totals, terminated, truncated, infos = self._llc_step(llc_actions)
        ended = terminated | truncated
        self._summarize(np.flatnonzero(ended), infos)
        running = np.flatnonzero(~ended)
        self._choose_latents(running[self.llc.steps[running] % self.cfg.decimation == 0], out)
        self._prepare(running)
        if len(running):  # the new reference shows in the observation
            now = self.llc.observation_batch()
            for key in out:
                out[key][running] = now[key][running]
        return out, totals, terminated, truncated, infos

    def _summarize(self, rows: np.ndarray, infos: list[dict]) -> None:
        for j in rows:
            infos[j]["hlc_episode"] = self.episode_summary(j, infos[j]["llc_episode"])

    # ---- metrics ----------------------------------------------------------------------
    ALL_STEP_ERRORS = ("ee_pos", "ee_ori", "vel_xy", "yaw_rate")  # averaged over every step: errors_all

    def _record_errors(self) -> None:
        """Every env's EE position and orientation errors summed after the settling time
        (``err_sum[:, :2]``), and the four errors of :attr:`ALL_STEP_ERRORS` summed over every
        step from the start (``err_sum[:, 2:]``): what scores an episode that falls before the
        settling time ends (docs/evaluate.md)."""
        c = self.llc.context
        settled = self.llc.steps > self.llc.settle_steps
        ee = np.stack((position_error(c.ee_pos_h, c.cmd.ee_pos), orientation_error(c.ee_rot_h, c.cmd.ee_rot)), axis=-1)
        vel = np.stack(
            (planar_velocity_error(c.lin_vel_h, c.cmd.vel), yaw_rate_error(c.ang_vel_h[:, 2], c.cmd.vel[:, 2])), axis=-1
        )
        self.err_sum[:, :2] += np.where(settled[:, None], ee, 0.0)
        self.err_sum[:, 2:] += np.concatenate((ee, vel), axis=-1)
        self.err_n += settled

    def episode_summary(self, j: int, llc_episode: dict) -> dict:
        """``errors``: after settling (NaN if the episode ended before); ``errors_all``: over every step."""
        n, steps = self.err_n[j], max(int(llc_episode["length"]), 1)
        pos, ori = (self.err_sum[j, :2] / n).tolist() if n else (float("nan"), float("nan"))
        whole = dict(zip(self.ALL_STEP_ERRORS, (self.err_sum[j, 2:] / steps).tolist()))
        return {**llc_episode, "errors": {"ee_pos": pos, "ee_ori": ori, **llc_episode["errors"]}, "errors_all": whole}

    def set_curriculum(self, factor: float) -> None:
        """HLC training keeps the LLC's curriculum at 1 (Sec. III-D.2); accepted for the trainer."""

    def critic_slice(self, name: str) -> tuple[int, int]:
        """The LLC env's (the system env's observation is the LLC's): what a state estimator of the
        learning policy regresses (``llc_ppo.estimator`` / ``hlc_ppo.estimator``, pake/rl/estimator.py)."""
        return self.llc.critic_slice(name)

    def close(self) -> None:
        self.llc.close()
