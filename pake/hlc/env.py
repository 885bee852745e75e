"""The whole system as an environment (paper Sec. III-D): HLC → KNF → partial reference → LLC.

Every HLC step: the action a ∈ R^12 becomes a latent z = λ·tanh(a) (Eq. 1, λ = latent scale),
the KNF decodes (z, current EE target) into a partial reference, whose (h, roll, pitch) become the
LLC's torso command and whose arm joints become the arm's PD targets; the LLC then acts on the
legs. The same env trains either side: ``learner="hlc"`` (the LLC is a frozen policy inside) or
``learner="llc"`` (fine-tuning, with the HLC frozen inside). Without an HLC policy, z = 0 — the
paper's (−)HLC ablation.

HLC rate: the HLC chooses z every ``decimation`` LLC steps (default 2: 50 Hz), while the KNF
decodes (z, target) at the LLC's 100 Hz so the reference follows the moving target. The latent
picks one of the redundant solutions, a slowly varying choice; at 50 Hz the HLC's episodes have
half the decisions, which shortens its credit assignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import gymnasium as gym
import numpy as np
import torch

from pake.eval.metrics import orientation_error, position_error
from pake.hlc.bezier import WEIGHT_RANGE, RationalBezier, sample_trajectory
from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.mdp.commands import Commands, lerp_range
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
    bezier_weights: tuple[float, float] = WEIGHT_RANGE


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
    ):
        if learner != "llc" and llc_policy is None:
            raise ValueError("a frozen LLC policy is needed unless the LLC is the learner")
        self.cfg, self.knf, self.learner = cfg, knf, learner
        self.llc_policy, self.hlc_policy = llc_policy, hlc_policy
        self.render_mode = None
        self.llc = LLCEnv(spec, cfg.llc)
        self.llc.set_curriculum(1.0)  # curriculum factors at their maximum (Sec. III-D.2)
        self.robot = spec
        self.observation_space = self.llc.observation_space
        dim = knf.latent_dim if learner == "hlc" else self.llc.action_space.shape[0]
        clip = cfg.action_clip if learner == "hlc" else cfg.llc.action_clip
        self.action_space = gym.spaces.Box(-clip, clip, (dim,), np.float32)
        if cfg.decimation < 1:
            raise ValueError(f"decimation={cfg.decimation}: expected at least 1")
        self.traj: RationalBezier | None = None
        self.ref_applied: np.ndarray | None = None
        self.ref_pending = np.zeros(spec.ref_dim)
        self.z = np.zeros(knf.latent_dim)

    # ---- the loop ---------------------------------------------------------------------
    def latent(self, hlc_action: np.ndarray | None) -> np.ndarray:
        """z = λ·tanh(a) (Eq. 1); no HLC → z = 0."""
        if hlc_action is None:
            return np.zeros(self.knf.latent_dim)
        a = np.clip(hlc_action, -self.cfg.action_clip, self.cfg.action_clip)
        return self.cfg.latent_scale * np.tanh(a)

    def decode(self, z: np.ndarray, pose: np.ndarray) -> np.ndarray:
        return _decode_many(self.knf, z[None], pose[None])[0]

    def target_pose(self) -> np.ndarray:
        return self.traj.pose(self.llc.t * self.cfg.llc.world.control_dt)

    @staticmethod
    def _prepare_many(envs: list[SystemEnv]) -> None:
        """Decode each env's reference for its coming LLC step (current EE target, one batched
        KNF call) and hand it to the LLC, so the next observation already shows it — what a
        frozen LLC and a learning one see."""
        if not envs:
            return
        poses = np.stack([e.target_pose() for e in envs])
        refs = _decode_many(envs[0].knf, np.stack([e.z for e in envs]), poses)
        for e, ref, pose in zip(envs, refs, poses):
            e.ref_pending = ref
            e.llc.set_reference(ref, pose)

    def _llc_step(self, llc_action: np.ndarray):
        """One LLC step on the prepared reference; the smoothness penalty joins r_neg per step."""
        d = 0.0 if self.ref_applied is None else float(np.sum(np.square(self.ref_pending - self.ref_applied)))
        self.ref_applied = self.ref_pending
        obs, r, terminated, truncated, info = self.llc.step(llc_action)
        self._record_errors()
        return obs, r * math.exp(-NEG_GAIN * self.cfg.smoothness * d), terminated, truncated, info

    def _hlc_latent(self, obs: dict) -> np.ndarray:
        return self.latent(self.hlc_policy(obs) if self.hlc_policy is not None else None)

    @staticmethod
    def _choose_latents(envs: list[SystemEnv]) -> None:
        """The frozen HLC re-chooses z for these envs (one batched inference); none: z = 0."""
        if not envs:
            return
        hlc = envs[0].hlc_policy
        actions = _act_many(hlc, [e.llc.observation() for e in envs]) if hlc is not None else [None] * len(envs)
        for e, a in zip(envs, actions):
            e.z = e.latent(a)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        options = options or {}
        duration = self.cfg.llc.episode_s
        self.traj = options.get("trajectory") or sample_trajectory(
            self.knf.chain, self.robot, rng, duration, self.cfg.bezier_weights
        )
        vel = options.get("velocity")
        vel = sample_velocity(rng, self.cfg.llc) if vel is None else np.asarray(vel, dtype=float)
        pose0 = self.traj.pose(0.0)
        ref0 = self.decode(np.zeros(self.knf.latent_dim), pose0)
        standing = bool(np.linalg.norm(vel) < self.cfg.llc.commands.standing_speed)
        cmd = Commands(
            vel=vel,
            base=ref0[:3],
            arm=ref0[3:],
            ee_pos=pose0[:3],
            ee_rot=quat_wxyz_to_matrix(pose0[3:]),
            standing=standing,
        )
        _, info = self.llc.reset(seed=int(rng.integers(2**31)), options={"commands": cmd})
        self.ref_applied = None
        self.errors: dict[str, list[float]] = {"pos": [], "ori": []}
        self.z = np.zeros(self.knf.latent_dim) if self.learner == "hlc" else self._hlc_latent(self.llc.observation())
        SystemEnv._prepare_many([self])
        return self.llc.observation(), info

    def step(self, action: np.ndarray | None):
        """learner "hlc": one HLC step (``decimation`` LLC steps, the frozen LLC acting);
        learner "llc" or None (evaluation): one LLC step, the frozen HLC (if any) re-choosing z
        every ``decimation`` steps."""
        return SystemEnv.step_many([self], [action])[0]

    @staticmethod
    def step_many(envs: list[SystemEnv], actions: list) -> list[tuple]:
        """:meth:`step` for several envs in lockstep: the KNF decodes and the frozen policies'
        inference run as one batch over the envs (≈ 4x faster for a worker's group than one by
        one). The envs must share their KNF and frozen policies (built by the same factory)."""
        n, first = len(envs), envs[0]
        out: list = [None] * n
        totals = np.zeros(n)
        if first.learner == "hlc":
            for e, a in zip(envs, actions):
                e.z = e.latent(a)
            live = list(range(n))
            for _ in range(first.cfg.decimation):
                if not live:
                    break
                SystemEnv._prepare_many([envs[i] for i in live])
                llc_actions = _act_many(first.llc_policy, [envs[i].llc.observation() for i in live])
                for i, a in zip(live, llc_actions):
                    out[i] = envs[i]._llc_step(a)
                    totals[i] += out[i][1]
                live = [i for i in live if not (out[i][2] or out[i][3])]
        else:
            if first.learner == "llc":
                llc_actions = actions
            else:
                llc_actions = _act_many(first.llc_policy, [e.llc.observation() for e in envs])
            out = [e._llc_step(a) for e, a in zip(envs, llc_actions)]
            totals[:] = [o[1] for o in out]
            live = [e for e, o in zip(envs, out) if not (o[2] or o[3])]
            SystemEnv._choose_latents([e for e in live if e.llc.t % e.cfg.decimation == 0])
            SystemEnv._prepare_many(live)
        results = []
        for e, (_, _, terminated, truncated, info), total in zip(envs, out, totals):
            if terminated or truncated:
                info["hlc_episode"] = e.episode_summary(info["llc_episode"])
            results.append((e.llc.observation(), float(total), terminated, truncated, info))
        return results

    # ---- metrics ----------------------------------------------------------------------
    def _record_errors(self) -> None:
        c = self.llc.ctx
        self.errors["pos"].append(float(position_error(c.ee_pos_h, c.cmd.ee_pos)))
        self.errors["ori"].append(float(orientation_error(c.ee_rot_h, c.cmd.ee_rot)))

    def episode_summary(self, llc_episode: dict) -> dict:
        settle = self.llc.settle_steps
        pos, ori = np.array(self.errors["pos"][settle:]), np.array(self.errors["ori"][settle:])
        return {
            **llc_episode,
            "errors": {
                "ee_pos": float(pos.mean()) if len(pos) else float("nan"),
                "ee_ori": float(ori.mean()) if len(ori) else float("nan"),
                **llc_episode["errors"],
            },
        }

    def set_curriculum(self, factor: float) -> None:
        """HLC training keeps the LLC's curriculum at 1 (Sec. III-D.2); accepted for the trainer."""

    def close(self) -> None:
        self.llc.close()


def _decode_many(knf, z: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """KNF decode of a batch of (z, EE pose) pairs into float64 partial references."""
    with torch.no_grad():
        q = knf.decode(torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(poses, dtype=torch.float32))
    return q.double().numpy()


def _act_many(policy, observations: list[dict]) -> np.ndarray:
    """One batched inference of a frozen policy over several envs' observations."""
    batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    return policy(batch)
