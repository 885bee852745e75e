"""VBC baseline (docs/baselines.md): the arm's DLS IK (pake/kinematics/dls_ik.py) and the VBC env
(pake/eval/vbc.py) on a smoke LLC."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console

from pake.hlc.bezier import RationalBezier
from pake.hlc.env import HLCEnvConfig
from pake.kinematics import PartialChain
from pake.kinematics.dls_ik import DAMPING, N_TORSO, ArmIK, dls_step, target_in_base
from pake.kinematics.rotations import euler_rp_to_matrix
from pake.robot import RobotSpec, load_spec
from stages import train_llc
from stages.common import StageOptions

SPEC = load_spec()
IK = ArmIK.from_spec(SPEC)
POS_TOL, ORI_TOL = 1e-3, 1e-2  # m, rad: "converged"
STALL_POS = 0.1  # m: a stalled solve stays this far from its target


def in_limits(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return IK.low + (IK.high - IK.low) * torch.rand((n, IK.low.numel()), generator=g, dtype=torch.float64)


def azimuth(q: torch.Tensor) -> float:
    """The EE's direction about joint1's axis (the arm's yaw), in the trunk frame."""
    axis = torch.tensor(SPEC.arm_chain[0].xyz[:2], dtype=torch.float64)  # the mount, under joint1
    x, y = (IK.pos_rot(q)[0][0, :2] - axis).tolist()
    return math.atan2(y, x)


def pose_errors(q: torch.Tensor, p: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    e = IK.error(q, p, r)
    return e[:, :3].norm(dim=-1), e[:, 3:].norm(dim=-1)


def test_dls_step_is_the_damped_pseudo_inverse():
    """Δq = Jᵀ(JJᵀ + λ²I)⁻¹e equals the damped normal equations' (JᵀJ + λ²I)⁻¹Jᵀe."""
    g = torch.Generator().manual_seed(0)
    jac, err = (
        torch.randn((5, 6, 6), generator=g, dtype=torch.float64),
        torch.randn((5, 6), generator=g, dtype=torch.float64),
    )
    normal = torch.linalg.solve(
        jac.transpose(-1, -2) @ jac + DAMPING**2 * torch.eye(6, dtype=torch.float64),
        (jac.transpose(-1, -2) @ err[..., None]),
    )
    assert torch.allclose(dls_step(jac, err), normal[..., 0], atol=1e-9)


def test_iterated_dls_converges_on_reachable_targets_near_the_start():
    """FK of random in-limit postures, started 0.2 rad away: iterated, the IK reaches them."""
    target = in_limits(16, seed=1)
    p, r = IK.pos_rot(target)
    g = torch.Generator().manual_seed(2)
    start = (target + 0.2 * torch.randn(target.shape, generator=g, dtype=torch.float64)).clamp(IK.low, IK.high)
    pos, ori = pose_errors(IK.solve(start, p, r, iterations=40), p, r)
    assert bool((pos < POS_TOL).all()) and bool((ori < ORI_TOL).all()), (pos.max(), ori.max())


def test_every_output_is_within_the_arm_limits():
    """Targets beyond reach (2 m away) and starts outside the limits: results stay within them."""
    start = in_limits(32, seed=3)
    start[:8] = start[:8] + 0.5 * torch.sign(start[:8])  # outside the limits, as a measured overshoot may be
    p, r = IK.pos_rot(in_limits(32, seed=4))
    p = p + 2.0 * torch.nn.functional.normalize(p, dim=-1)
    for iterations in (1, 5):
        q = IK.solve(start, p, r, iterations)
        assert bool(((q >= IK.low) & (q <= IK.high)).all())
    assert bool(((q == IK.low) | (q == IK.high)).any())  # pulled past them, the targets hold some joints there


def test_dls_stalls_at_joint1s_limit_on_a_target_reachable_from_another_posture():
    """joint1 (the arm's yaw) at its upper limit, the arm at home: the EE points 150° to the left.
    The target lies 0.7 rad further round, past the limit for this arm posture, but another
    posture reaches it (facing the other way, reaching back over the base: ``witness``). DLS from
    the start pushes joint1 into its limit and stays there, far from the target; from near the
    witness it converges — the local minimum a decoupled arm IK is left in."""
    hi = IK.high[0].item()
    start = torch.as_tensor(SPEC.nominal_arm, dtype=torch.float64)[None].clone()
    start[0, 0] = hi
    witness = torch.tensor([[hi + 0.7 - math.pi, 0.2, -2.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    assert bool(((witness >= IK.low) & (witness <= IK.high)).all())
    p, r = IK.pos_rot(witness)
    assert azimuth(start) == pytest.approx(hi, abs=0.05)  # the arm's EE points along joint1
    assert (azimuth(witness) - hi) % (2 * math.pi) == pytest.approx(0.7, abs=0.05)  # 0.7 rad past it
    stuck = IK.solve(start, p, r, iterations=100)
    pos, _ = pose_errors(stuck, p, r)
    assert stuck[0, 0].item() == hi and pos.item() > STALL_POS
    more = IK.solve(stuck, p, r, iterations=20)  # stuck: more iterations do not help
    assert pose_errors(more, p, r)[0].item() > STALL_POS and more[0, 0].item() == hi
    pos, ori = pose_errors(IK.solve(witness + 0.1, p, r, iterations=40), p, r)
    assert pos.item() < POS_TOL and ori.item() < ORI_TOL


def test_targets_move_into_the_trunk_frame_as_the_fk_of_the_whole_chain_has_them():
    """FK of (torso, arm) in H, moved by target_in_base, is the arm chain's FK in the trunk frame."""
    g = torch.Generator().manual_seed(5)
    n = 8
    low, high = torch.as_tensor(SPEC.ref_low), torch.as_tensor(SPEC.ref_high)
    q = low + (high - low) * torch.rand((n, SPEC.ref_dim), generator=g, dtype=torch.float64)
    p_h, r_h = PartialChain.from_spec(SPEC).pos_rot(q)
    p_b, r_b = target_in_base(q[:, :N_TORSO], p_h, r_h)
    p_arm, r_arm = IK.pos_rot(q[:, N_TORSO:])
    assert torch.allclose(p_b, p_arm, atol=1e-12) and torch.allclose(r_b, r_arm, atol=1e-12)
    assert torch.allclose(euler_rp_to_matrix(q[:, 1], q[:, 2]) @ r_b, r_h, atol=1e-12)


# ---- the VBC env ---------------------------------------------------------------------------
SMOKE_LLC = [
    "ppo.n_envs=2",
    "ppo.n_steps=64",
    "ppo.batch_size=64",
    "ppo.n_workers=0",
    "ppo.total_timesteps=128",
    "env.episode_s=0.5",
    "env.settle_s=0.1",
]


@dataclass(frozen=True)
class Inputs:
    spec: RobotSpec
    env: HLCEnvConfig
    artifact: Path


@pytest.fixture(scope="module")
def smoke_llc(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("vbc")
    opts = StageOptions(profile="smoke", artifacts_dir=root, overrides=SMOKE_LLC, console=Console(file=io.StringIO()))
    return train_llc.run(opts).path


def test_vbc_env_runs_episodes_with_the_arm_on_dls_and_the_torso_at_nominal(smoke_llc):
    from pake.eval.vbc import IK_ITERATIONS_PER_STEP, build_vbc

    cfg = HLCEnvConfig()
    cfg.llc.episode_s, cfg.llc.settle_s = 0.2, 0.1  # 20 policy steps, errors after 10
    env = build_vbc(Inputs(SPEC, cfg, smoke_llc), num_envs=2)
    ref = np.concatenate(([SPEC.nominal_base_height, 0.0, 0.0], SPEC.nominal_arm + 0.4))
    pose = PartialChain.from_spec(SPEC).pose(torch.as_tensor(ref[None]))[0].numpy()
    traj = RationalBezier(np.tile(pose[:3], (4, 1)), np.ones(4), pose[3:], pose[3:], cfg.llc.episode_s)
    for j in range(env.num_envs):
        env.reset_env(j, seed=j, options={"trajectory": traj, "velocity": np.array([0.3, 0.0, 0.0])})
    home = env.llc.context.state.q[:, env.llc.n_legs :]
    assert np.allclose(home, SPEC.nominal_arm, atol=1e-6)  # episodes start at the home posture
    summaries = {}
    for _ in range(int(round(cfg.llc.episode_s / cfg.llc.world.control_dt))):
        c = env.llc.context  # measured state before the step: the arm command is one DLS step from it
        torso, q_arm = torch.as_tensor(c.torso), torch.as_tensor(c.state.q[:, env.llc.n_legs :])
        p_b, r_b = target_in_base(torso, torch.as_tensor(c.cmd.ee_pos), torch.as_tensor(c.cmd.ee_rot))
        expected = IK.solve(q_arm, p_b, r_b, IK_ITERATIONS_PER_STEP).numpy()
        assert np.allclose(env.llc.cmd.arm, expected, atol=1e-9)
        assert np.allclose(env.llc.cmd.base, [SPEC.nominal_base_height, 0.0, 0.0])
        assert np.allclose(c.cmd.ee_pos, pose[:3])
        _, _, terminated, truncated, infos = env.step_batch(None)
        c = env.llc.context  # the measured EE is the FK of the measured trunk pose and arm joints
        p_arm, r_arm = IK.pos_rot(torch.as_tensor(c.state.q[:, env.llc.n_legs :]))
        p_b, r_b = target_in_base(torch.as_tensor(c.torso), torch.as_tensor(c.ee_pos_h), torch.as_tensor(c.ee_rot_h))
        assert np.allclose(p_b, p_arm, atol=1e-4) and np.allclose(r_b, r_arm, atol=1e-4)
        for j in np.flatnonzero(terminated | truncated):
            summaries.setdefault(int(j), infos[j]["hlc_episode"])
        if len(summaries) == env.num_envs:
            break
    env.close()
    assert sorted(summaries) == [0, 1]
    for s in summaries.values():
        assert s["fell"] or np.isfinite(s["errors"]["ee_pos"])
