"""The Umi-on-Legs baseline (docs/baselines.md): its EE reward and σ curriculum on hand-built
states, its target observations against their formula, a smoke training that resumes after an
interruption, and the evaluation env built from its artifact."""

from __future__ import annotations

import io
import json
import math
import types

import numpy as np
import pytest
from rich.console import Console

from pake.config import resolve
from pake.errors import PakeError
from pake.hlc.bezier import RationalBezier
from pake.hlc.env import HLCEnvConfig
from pake.llc.env import LLCEnvConfig
from pake.mdp.commands import Commands
from pake.mdp.context import FeetTimers, build_context
from pake.mdp.frames import quat_wxyz_to_matrix, rot6d, rot_z
from pake.robot import load_spec
from pake.sim.world import RobotState
from pake.umi import curriculum as C
from pake.umi.env import UmiEnv, UmiEnvConfig, reward_at
from pake.umi.observations import TARGET_TIMES, relative_targets
from pake.umi.rewards import UMI_POSE_SCALE, UmiRewardConfig, ee_pose_kernel
from stages import train_umi
from stages.common import StageOptions

SPEC = load_spec()
N = len(SPEC.actuated)


# ---- reward and σ curriculum on hand-built states ----------------------------------------------
def ctx_with_ee(ee_pos: np.ndarray, ee_rot: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray):
    """A standing robot at the origin, yaw 0 (H = world but for z), its EE at the given pose."""
    state = RobotState(
        base_pos=np.array([0.0, 0.0, 0.40]), base_quat=np.array([0.0, 0.0, 0.0, 1.0]), base_rot=np.eye(3),
        base_lin_vel=np.zeros(3), base_ang_vel=np.zeros(3), q=np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm)),
        qd=np.zeros(N), tau=np.zeros(N), power=0.0, foot_pos=np.zeros((4, 3)), foot_vel=np.zeros((4, 3)),
        foot_contact=np.ones(4, dtype=bool), ee_pos=ee_pos, ee_quat=np.array([0.0, 0.0, 0.0, 1.0]), ee_rot=ee_rot,
        ee_lin_vel=np.zeros(3), ee_ang_vel=np.zeros(3), fall_contact=False, arm_contact=False,
    )  # fmt: skip
    cmd = Commands(vel=np.zeros(3), base=np.zeros(3), arm=SPEC.nominal_arm, ee_pos=target_pos, ee_rot=target_rot)
    return build_context(
        state, cmd, dt=0.01, lambda_c=1.0, actions=np.zeros((3, N)), qd_prev=np.zeros(N),
        q_nominal=state.q, feet=FeetTimers(4),
    )  # fmt: skip


def ee_term(cfg: UmiRewardConfig, ctx) -> float:
    """The weighted ee_pose term of UMI's reward with ``cfg`` (at the curriculum's level 0)."""
    reward = reward_at(UmiEnvConfig(rewards=cfg), 0)
    _, terms = reward.weighted(ctx)
    return float(terms[reward.names.index("ee_pose")])


def test_the_ee_reward_is_4_on_target_and_follows_umis_formula_off_it():
    p, r = np.array([0.5, 0.1, 0.6]), rot_z(0.4)
    cfg = UmiRewardConfig()
    assert ee_term(cfg, ctx_with_ee(p, r, p, r)) == pytest.approx(4.0)
    # 0.1 m off and turned 0.3 rad about z: 4 · exp(−0.1² / σ_p) · exp(−0.3 / σ_o)
    ctx = ctx_with_ee(p + np.array([0.0, 0.1, 0.0]), r @ rot_z(0.3), p, r)
    want = 4.0 * math.exp(-0.01 / cfg.sigma_pos) * math.exp(-0.3 / cfg.sigma_orn)
    assert ee_term(cfg, ctx) == pytest.approx(want)
    assert (cfg.sigma_pos, cfg.sigma_orn, UMI_POSE_SCALE) == (1.0, 4.0, 4.0)  # UMI's initial level and scale
    narrow = UmiRewardConfig(sigma_pos=0.01, sigma_orn=0.5)
    assert ee_term(narrow, ctx) == pytest.approx(4.0 * math.exp(-1.0) * math.exp(-0.6))
    assert ee_pose_kernel(0.0, 0.0, 0.1, 0.1) == pytest.approx(1.0)


def errs(pos: float, ori: float) -> dict:
    """The trainer's summary of recent episodes, as far as the σ gate reads it."""
    return {"err_ee_pos": pos, "err_ee_ori": ori}


def test_the_sigma_curriculum_narrows_the_kernel_one_gated_level_at_a_time():
    cfg = C.SigmaCurriculum(min_iterations=2)
    start = (1.0, 4.0)
    ladder = [C.sigmas(cfg, start, k) for k in range(C.top_level(cfg) + 2)]
    assert ladder == [(1.0, 4.0), (0.5, 2.0), (0.1, 1.0), (0.05, 1.0), (0.01, 0.5), (0.005, 0.5), (0.005, 0.5)]
    # Level 0 → 1 needs mean settled errors below 0.8 m and 0.8 rad; 3 → 4 below 0.2 m and 0.2 rad.
    assert C.sigma_gate(cfg, 0, errs(0.7, 0.7)) and not C.sigma_gate(cfg, 0, errs(0.7, 0.9))
    assert not C.sigma_gate(cfg, 0, errs(float("nan"), 0.1))  # no settled episode yet
    assert not C.sigma_gate(cfg, 0, {})
    assert C.sigma_gate(cfg, 3, errs(0.19, 0.19)) and not C.sigma_gate(cfg, 3, errs(0.21, 0.1))
    assert not C.sigma_gate(cfg, C.top_level(cfg), errs(0.0, 0.0))  # the top
    # The trainer's curriculum: one level per passing iteration after min_iterations at a level,
    # never back; its factor (what the envs get) is the level.
    levels = C.SigmaLevels(cfg)
    trace = []
    good, bad = errs(0.3, 0.5), errs(0.9, 0.9)  # 0.3 m / 0.5 rad meets the gates of levels 1 to 3, not 4
    for summary in (good, good, good, good, bad, good, good, good, good):
        levels.advance(summary)
        trace.append(levels.factor)
    assert trace == [0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0]
    # The env's reward at a level uses that level's σ.
    fn = dict((name, f) for name, f, _, _ in reward_at(UmiEnvConfig(sigma=cfg), 2).terms)["ee_pose"]
    assert fn.keywords == {"sigma_pos": 0.1, "sigma_orn": 1.0}


def test_a_bad_sigma_curriculum_is_refused_naming_the_key():
    with pytest.raises(PakeError, match=r"env\.sigma\.min_iterations"):
        resolve(train_umi.UmiTrainConfig, train_umi.PROFILES, "smoke", ["env.sigma.min_iterations=0"])
    with pytest.raises(PakeError, match=r"env\.sigma\.levels\[0\]\.sigma_pos"):
        resolve(train_umi.UmiTrainConfig, train_umi.PROFILES, "smoke", ["env.sigma.levels=[[0.0, 1.0, 0.5, 0.5]]"])


# ---- observations --------------------------------------------------------------------------
def test_relative_targets_are_the_targets_minus_the_ee_in_h():
    ee_pos, ee_rot = np.array([0.5, 0.0, 0.4]), rot_z(math.pi / 2)
    targets = np.array([[0.6, 0.1, 0.4], [0.5, 0.0, 0.7]])
    rots = np.stack((np.eye(3), rot_z(math.pi / 2)))
    out = relative_targets(ee_pos, ee_rot, targets, rots)
    assert out.shape == (2, 9)
    assert out[0, :3] == pytest.approx([0.1, 0.1, 0.0]) and out[1, :3] == pytest.approx([0.0, 0.0, 0.3])
    # R* R_eeᵀ = R_z(−90°): columns (0, −1, 0) and (1, 0, 0); the second target has the EE's orientation.
    assert out[0, 3:] == pytest.approx([0.0, -1.0, 0.0, 1.0, 0.0, 0.0], abs=1e-12)
    assert out[1, 3:] == pytest.approx([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], abs=1e-12)


def moving_target() -> RationalBezier:
    points = np.array([[0.45, 0.0, 0.55], [0.55, 0.1, 0.60], [0.50, -0.1, 0.65], [0.40, 0.0, 0.60]])
    q1 = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
    return RationalBezier(points, np.array([1.0, 2.0, 2.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]), q1, 1.0)


def test_the_env_observes_the_targets_ahead_relative_to_the_ee_and_acts_on_18_joints():
    env = UmiEnv(SPEC, UmiEnvConfig(episode_s=1.0, settle_s=0.3))
    names = [name for name, _ in env.obs.layout("actor")]
    assert names == ["legs_history", "arm_history", "torso_history", "action_history", "ee_targets"]
    assert env.action_space.shape == (N,)
    traj = moving_target()
    obs, _ = env.reset(seed=3, options={"trajectory": traj, "velocity": np.array([1.0, 0.0, 0.0])})
    action = np.full(N, 0.2)
    for _ in range(5):
        obs, *_ = env.step(action)
    t = env.t * env.cfg.world.control_dt
    ctx = env.ctx
    assert env.q_target[0] == pytest.approx(np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm)) + 0.25 * 0.2)
    assert ctx.cmd.ee_pos == pytest.approx(traj.position(t))  # the reward's target: the pose now
    poses = traj.pose(t + np.asarray(TARGET_TIMES))
    want = np.concatenate(
        (poses[:, :3] - ctx.ee_pos_h, rot6d(quat_wxyz_to_matrix(poses[:, 3:]) @ ctx.ee_rot_h.T)), axis=-1
    )
    start = sum(size for name, size in env.obs.layout("actor")[:-1])
    assert obs["actor"][start:] == pytest.approx(want.ravel(), abs=1e-5)  # float32 observations
    assert np.abs(want[0, :3]).max() > 1e-3  # a real offset, not a trivially zero one
    env.set_curriculum(2.0)
    fn = dict((name, f) for name, f, _, _ in env.reward.terms)["ee_pose"]
    assert fn.keywords == {"sigma_pos": 0.1, "sigma_orn": 1.0}
    env.close()


# ---- the stage and the evaluation env --------------------------------------------------------
SMOKE = [
    "ppo.n_envs=2",
    "ppo.n_workers=0",
    "ppo.n_steps=64",
    "ppo.batch_size=64",
    "ppo.total_timesteps=384",
    "ppo.checkpoint_every=1",
    "env.episode_s=0.5",
    "env.settle_s=0.1",
]


def opts(root, *extra) -> StageOptions:
    return StageOptions(
        profile="smoke", artifacts_dir=root, overrides=[*SMOKE, *extra], console=Console(file=io.StringIO(), width=200)
    )


def test_train_umi_resumes_after_an_interruption_and_its_env_runs_in_evaluate(tmp_path, monkeypatch):
    from pake.rl.callbacks import TrainingCallback

    calls = {"n": 0}
    orig = TrainingCallback._on_rollout_end

    def interrupt_after_two(self):
        orig(self)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(TrainingCallback, "_on_rollout_end", interrupt_after_two)
    with pytest.raises(KeyboardInterrupt):
        train_umi.run(opts(tmp_path))
    monkeypatch.setattr(TrainingCallback, "_on_rollout_end", orig)
    partial = next((tmp_path / "umi").glob(".partial-*"))
    assert json.loads((partial / "checkpoint" / "state.json").read_text())["num_timesteps"] == 128

    art = train_umi.run(opts(tmp_path))
    assert art.kind == "umi" and art.metrics["env_steps"] == 384 and not art.verify()
    assert "resuming from step 128" in (art.path / "log.txt").read_text()
    steps = [int(r.split(",")[0]) for r in (art.path / "learning_curve.csv").read_text().splitlines()[1:]]
    assert steps == [128, 256, 384]
    assert (art.path / "learning_curve.png").is_file() and (art.path / "policy.safetensors").is_file()
    assert train_umi.run(opts(tmp_path)).manifest["created"] == art.manifest["created"]  # up to date

    from pake.umi.eval import build_umi

    llc = LLCEnvConfig(episode_s=0.3, settle_s=0.1)
    inputs = types.SimpleNamespace(spec=SPEC, env=HLCEnvConfig(llc=llc), artifact=art.path)
    env = build_umi(inputs, num_envs=1)
    target = RationalBezier(np.tile([0.5, 0.0, 0.6], (4, 1)), np.ones(4), np.array([1.0, 0, 0, 0]),
                            np.array([1.0, 0, 0, 0]), 0.3)  # fmt: skip
    env.reset_env(0, seed=7, options={"trajectory": target, "velocity": np.array([1.0, 0.0, 0.5])})
    for _ in range(env.max_steps):
        _, _, terminated, truncated, infos = env.step_batch(None)
        if terminated[0] or truncated[0]:
            break
    summary = infos[0]["hlc_episode"]
    assert {"reward", "length", "fell", "errors", "errors_all", "arm_contact", "power", "terms"} <= set(summary)
    assert set(summary["errors"]) >= {"ee_pos", "ee_ori", "vel_xy", "yaw_rate"}
    assert math.isfinite(summary["errors"]["ee_pos"]) or summary["fell"]
    assert math.isnan(summary["errors"]["vel_xy"]) and math.isnan(summary["errors_all"]["yaw_rate"])
    assert math.isfinite(summary["errors_all"]["ee_ori"])
    env.close()
