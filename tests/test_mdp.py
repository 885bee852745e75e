"""LLC MDP terms on hand-built states: rewards, observation layout and history order,
curriculum, command ranges, terminations (paper Sec. III-C)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pake.config import id_dict, set_key
from pake.kinematics.self_collision import ArmBodyCollision
from pake.mdp import rewards as R
from pake.mdp.commands import CommandRanges, Commands, CommandSampler, lerp_range
from pake.mdp.context import FeetTimers, build_context
from pake.mdp.curriculum import Curriculum, CurriculumConfig, curriculum_factor, passes_gate, range_growth
from pake.mdp.frames import quat_xyzw_to_matrix, rot_rp
from pake.mdp.observations import History, ObservationBuilder, ObservationConfig
from pake.mdp.terminations import TerminationConfig, fallen
from pake.robot import load_spec
from pake.sim.world import RobotState

SPEC = load_spec()
N = len(SPEC.actuated)
N_LEGS = len(SPEC.legs)


def quat_xyzw_from_matrix(r: np.ndarray) -> np.ndarray:
    import torch

    from pake.kinematics.rotations import matrix_to_quat

    w, x, y, z = matrix_to_quat(torch.as_tensor(r)[None])[0].tolist()
    return np.array([x, y, z, w])


def make_state(**kw) -> RobotState:
    base = dict(
        base_pos=np.array([1.0, 2.0, 0.40]),
        base_quat=np.array([0.0, 0.0, 0.0, 1.0]),
        base_lin_vel=np.zeros(3),
        base_ang_vel=np.zeros(3),
        q=np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm)),
        qd=np.zeros(N),
        tau=np.zeros(N),
        power=0.0,
        foot_pos=np.array([[1.2, 2.1, 0.0265], [1.2, 1.9, 0.0265], [0.8, 2.1, 0.0265], [0.8, 1.9, 0.0265]]),
        foot_vel=np.zeros((4, 3)),
        foot_contact=np.ones(4, dtype=bool),
        ee_pos=np.array([1.3, 2.0, 0.6]),
        ee_quat=np.array([0.0, 0.0, 0.0, 1.0]),
        ee_lin_vel=np.zeros(3),
        ee_ang_vel=np.zeros(3),
        fall_contact=False,
        arm_contact=False,
    )
    base.update(kw)
    base.setdefault("base_rot", quat_xyzw_to_matrix(base["base_quat"]))
    base.setdefault("ee_rot", quat_xyzw_to_matrix(base["ee_quat"]))
    return RobotState(**base)


def make_cmd(**kw) -> Commands:
    c = dict(
        vel=np.zeros(3),
        base=np.array([0.40, 0.0, 0.0]),
        arm=SPEC.nominal_arm.copy(),
        ee_pos=np.array([0.3, 0.0, 0.6]),
        ee_rot=np.eye(3),
        standing=False,
    )
    c.update(kw)
    return Commands(**c)


def ctx_of(state=None, cmd=None, lambda_c=1.0, actions=None, qd_prev=None, feet=None):
    state = state or make_state()
    return build_context(
        state,
        cmd or make_cmd(),
        dt=0.01,
        lambda_c=lambda_c,
        actions=np.zeros((3, N_LEGS)) if actions is None else actions,
        qd_prev=np.zeros(N) if qd_prev is None else qd_prev,
        q_nominal=np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm)),
        feet=feet or FeetTimers(4),
    )


# ---- context / frames ----------------------------------------------------------------------
def test_context_expresses_everything_in_the_heading_frame():
    yaw = 0.7
    r_yaw = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    v_h = np.array([0.5, -0.2, 0.0])
    state = make_state(base_quat=quat_xyzw_from_matrix(r_yaw @ rot_rp(0.1, -0.2)), base_lin_vel=r_yaw @ v_h)
    ctx = ctx_of(state)
    assert ctx.yaw == pytest.approx(yaw)
    assert (ctx.roll, ctx.pitch) == pytest.approx((0.1, -0.2))
    assert ctx.lin_vel_h == pytest.approx(v_h)
    assert ctx.height == pytest.approx(0.40)


# ---- rewards -------------------------------------------------------------------------------
def test_velocity_tracking_is_one_when_matched_and_follows_the_table():
    cmd = make_cmd(vel=np.array([1.0, 0.0, 0.5]))
    matched = ctx_of(make_state(base_lin_vel=np.array([1.0, 0.0, 0.0]), base_ang_vel=np.array([0, 0, 0.5])), cmd)
    assert R.velocity_tracking(matched) == pytest.approx(1.0)
    off = ctx_of(make_state(base_lin_vel=np.zeros(3)), cmd)  # ‖Δv‖² = 1, Δω = 0.5
    assert R.velocity_tracking(off) == pytest.approx(math.exp(-1.0 - 1.5 * 0.25))


def test_ee_pose_tracking_uses_position_and_6d_rotation_error():
    # EE at H (0.3, 0, 0.6), identity rotation: exactly the target.
    ctx = ctx_of()
    assert R.ee_pose_tracking(ctx) == pytest.approx(1.0)
    moved = ctx_of(cmd=make_cmd(ee_pos=np.array([0.4, 0.0, 0.6])))
    assert R.ee_pose_tracking(moved, sigma=0.05) == pytest.approx(math.exp(-0.01 / 0.05))


def test_torso_posture_weights_standing_by_ten():
    cmd = make_cmd(base=np.array([0.45, 0.0, 0.0]))
    walking = R.torso_posture(ctx_of(cmd=cmd))
    assert walking == pytest.approx(0.05**2)
    cmd.standing = True
    assert R.torso_posture(ctx_of(cmd=cmd)) == pytest.approx(10 * 0.05**2)


def test_nominal_pose_relaxes_with_far_torso_commands():
    q = np.concatenate((SPEC.nominal_legs + 0.1, SPEC.nominal_arm))
    near = R.nominal_pose(ctx_of(make_state(q=q), make_cmd(base=np.array([0.5, 0.0, 0.0]))))  # B = 0
    assert near == pytest.approx(math.sqrt(12 * 0.01))
    far = R.nominal_pose(ctx_of(make_state(q=q), make_cmd(base=np.array([0.3, 0.0, 0.0]))))  # B = 2
    assert far == pytest.approx(near / 3)


def test_action_smoothness_formula():
    a = np.zeros((3, 12))
    a[0], a[1], a[2] = 1.0, 0.5, 0.0  # a_{t-1}, a_{t-2}, a_{t-3}
    s = 0.5 * 12 * (0.0 + 1.0 - 1.0) ** 2 + 12 * 0.25
    assert R.action_smoothness(ctx_of(actions=a, lambda_c=0.5)) == pytest.approx(0.5 * s)


def test_foot_slip_counts_only_feet_in_contact():
    vel = np.zeros((4, 3))
    vel[0] = [0.2, 0.0, 0.0]
    vel[1] = [0.0, 0.3, 0.0]
    contact = np.array([True, False, True, True])
    ctx = ctx_of(make_state(foot_vel=vel, foot_contact=contact), lambda_c=0.5)
    assert R.foot_slip(ctx) == pytest.approx(0.5 * 0.04)


def test_foot_clearance_penalises_low_fast_feet():
    vel = np.zeros((4, 3))
    vel[2] = [1.0, 0.0, 0.0]
    ctx = ctx_of(make_state(foot_vel=vel))
    assert R.foot_clearance(ctx) == pytest.approx((0.0265 - 0.10) ** 2 * 1.0)


def test_airtime_pays_at_touchdown():
    feet = FeetTimers(4)
    feet.reset(np.array([True, True, True, False]))
    for _ in range(40):  # foot 3 in the air for 0.4 s
        feet.update(np.array([True, True, True, False]), 0.01)
    feet.update(np.ones(4, dtype=bool), 0.01)
    assert feet.touchdown.tolist() == [False, False, False, True]
    assert R.airtime(ctx_of(feet=feet), target=0.25) == pytest.approx(0.40 - 0.25)


def test_joint_terms_and_torque():
    qd = np.full(N, 2.0)
    ctx = ctx_of(make_state(qd=qd, tau=np.full(N, 3.0)), qd_prev=np.full(N, 1.0), lambda_c=0.5)
    assert R.torque(ctx) == pytest.approx(9.0 * N)
    assert R.joint_velocity(ctx) == pytest.approx(0.5 * 4.0 * N)
    assert R.joint_acceleration(ctx) == pytest.approx(0.5 * (1.0 / 0.01) ** 2 * N)


def test_reward_combines_as_rpos_times_exp_of_rneg():
    cfg = R.RewardConfig()
    reward = R.Reward(cfg)
    ctx = ctx_of(make_state(tau=np.full(N, 3.0)), make_cmd(base=np.array([0.45, 0.0, 0.0])))
    total, parts = reward(ctx)
    groups = {name: t.group for name, t in R.declared_terms(cfg)}
    r_pos = sum(v for k, v in parts.items() if groups[k] == "pos")
    r_neg = sum(v for k, v in parts.items() if groups[k] == "neg")
    assert r_neg < 0
    assert total == pytest.approx(max(r_pos, 0.0) * math.exp(0.1 * r_neg))
    assert list(parts) == list(groups)  # every declared term, logged in declaration order


def test_zero_scale_switches_a_term_off():
    cfg = R.RewardConfig(torque=0.0)
    assert "torque" not in R.Reward(cfg)(ctx_of())[1]


# ---- observations --------------------------------------------------------------------------
def test_history_is_newest_first():
    h = History(3, 2)
    h.reset(np.array([0.0, 0.0]))
    h.push(np.array([1.0, 1.0]))
    h.push(np.array([2.0, 2.0]))
    assert h.flat().tolist() == [2.0, 2.0, 1.0, 1.0, 0.0, 0.0]


def builder() -> ObservationBuilder:
    """An observation builder of one env of this robot (legs are the actuated joints, Sec. III-C.1)."""
    return ObservationBuilder(ObservationConfig(), N_LEGS, len(SPEC.arm), N_LEGS, len(SPEC.feet))


def test_observation_blocks_are_the_papers():
    ob = builder()
    ctx = ctx_of()
    ob.reset(ctx, np.random.default_rng(0), noise_scale=0.0)
    actor, critic = ob.layout("actor"), ob.layout("critic")
    assert [n for n, _ in actor] == [
        "legs_history",
        "arm_history",
        "torso_history",
        "action_history",
        "ee_target_history",
        "partial_reference",
        "velocity_command",
    ]
    assert critic[: len(actor)] == actor  # the critic adds privileged blocks after the actor's
    sizes = dict(critic)
    assert sizes["legs_history"] == 10 * 2 * N_LEGS and sizes["action_history"] == 3 * N_LEGS
    assert sizes["partial_reference"] == SPEC.ref_dim and sizes["contact_history"] == 10 * len(SPEC.feet)
    # Without noise the critic starts with exactly the actor's vector, and the partial reference
    # block is (h, roll, pitch, arm joints).
    assert np.array_equal(ob.critic()[: len(ob.actor())], ob.actor())
    off = sum(n for _, n in actor[:5])
    assert np.allclose(ob.actor()[off : off + SPEC.ref_dim], ctx.cmd.reference)


def test_actor_is_noisy_and_critic_is_not():
    ob = builder()
    ctx = ctx_of()
    ob.reset(ctx, np.random.default_rng(0), noise_scale=1.0)
    n = len(ob.actor())
    assert not np.allclose(ob.actor(), ob.critic()[:n])
    ob2 = builder()
    ob2.reset(ctx, np.random.default_rng(1), noise_scale=0.0)
    assert np.allclose(ob.critic(), ob2.critic())


def test_action_history_order():
    ob = builder()
    rng = np.random.default_rng(0)
    ob.reset(ctx_of(), rng, 0.0)
    for k in (1.0, 2.0):
        ob.update(ctx_of(), np.full(N_LEGS, k), rng, 0.0)
    layout = ob.layout()
    off = sum(n for _, n in layout[:3])
    acts = ob.actor()[off : off + 3 * N_LEGS].reshape(3, N_LEGS)
    assert acts[:, 0].tolist() == [2.0, 1.0, 0.0]


# ---- curriculum and commands ---------------------------------------------------------------
def test_curriculum_factor_grows_monotonically_to_one():
    cfg = CurriculumConfig(initial=0.3, decay=0.997)
    f = [curriculum_factor(cfg, k) for k in (0, 100, 1000, 5000)]
    assert f[0] == pytest.approx(0.3)
    assert all(a < b for a, b in zip(f, f[1:]))
    assert f[-1] > 0.999
    assert range_growth(cfg, 0.3) == pytest.approx(0.0) and range_growth(cfg, 1.0) == pytest.approx(1.0)


def test_command_ranges_widen_to_the_paper_ranges():
    ranges = CommandRanges(standing_prob=0.0)
    sampler = CommandSampler(SPEC, ranges)
    rng = np.random.default_rng(0)
    start = np.array([np.r_[c.vel, c.base] for c in (sampler.sample(rng, 0.0) for _ in range(300))])
    full = np.array([np.r_[c.vel, c.base] for c in (sampler.sample(rng, 1.0) for _ in range(300))])
    for i, name in enumerate(("vx", "vy", "wz", "height", "roll", "pitch")):
        lo0, hi0 = lerp_range(getattr(ranges, name), 0.0)
        lo1, hi1 = getattr(ranges, name)[1]
        assert lo0 <= start[:, i].min() and start[:, i].max() <= hi0
        assert lo1 <= full[:, i].min() and full[:, i].max() <= hi1
    assert full[:, 0].max() > 1.5 and full[:, 3].min() < 0.33  # reaches vx 2 m/s and h 0.3 m


def test_arm_targets_near_home_or_over_the_whole_arm_range():
    def arms(prob: float, seed: int = 0) -> np.ndarray:
        sampler = CommandSampler(SPEC, CommandRanges(arm_uniform_prob=prob))
        rng = np.random.default_rng(seed)
        return np.array([sampler.sample(rng, 1.0).arm for _ in range(400)])

    home, wide, mixed = arms(0.0), arms(1.0), arms(0.5)
    low, high = SPEC.ref_low[3:], SPEC.ref_high[3:]
    assert np.all(np.abs(home - SPEC.nominal_arm) < 5 * 0.15 + 1e-9)
    assert np.all((low <= wide) & (wide <= high))
    assert np.all(wide.std(axis=0) > 0.25 * (high - low))  # ≈ 0.29 of the range for a uniform
    far = np.any(np.abs(mixed - SPEC.nominal_arm) > 1.0, axis=1).mean()
    assert 0.25 < far < 0.6  # about half the episodes
    assert np.array_equal(arms(0.0, seed=5), arms(0.0, seed=5))


def test_whole_range_arm_targets_can_be_drawn_clear_of_the_body():
    check = ArmBodyCollision.from_spec(SPEC)

    def arms(avoid: bool) -> np.ndarray:
        sampler = CommandSampler(SPEC, CommandRanges(arm_uniform_prob=1.0, arm_avoid_body=avoid))
        rng = np.random.default_rng(3)
        return np.array([sampler.sample(rng, 1.0).arm for _ in range(400)])

    anywhere, clear = arms(False), arms(True)
    assert check.check(anywhere).sum() >= 5  # about 5 % of uniform postures reach into the body
    assert not check.check(clear).any()
    low, high = SPEC.ref_low[3:], SPEC.ref_high[3:]
    assert np.all((low <= clear) & (clear <= high))
    assert np.all(clear.std(axis=0) > 0.25 * (high - low))  # still the whole range, less the body


def test_ee_target_is_fk_of_the_partial_reference():
    sampler = CommandSampler(SPEC, CommandRanges())
    cmd = sampler.sample(np.random.default_rng(3), 1.0)
    import torch

    pose = sampler.chain.pose(torch.as_tensor(cmd.reference[None]))[0].numpy()
    assert np.allclose(cmd.ee_pos, pose[:3])


# ---- terminations --------------------------------------------------------------------------
def test_fall_conditions():
    cfg = TerminationConfig()
    assert not fallen(ctx_of(), cfg)
    assert fallen(ctx_of(make_state(fall_contact=True)), cfg)
    assert fallen(ctx_of(make_state(base_pos=np.array([0, 0, 0.1]))), cfg)
    tilted = quat_xyzw_from_matrix(rot_rp(1.2, 0.0))
    assert fallen(ctx_of(make_state(base_quat=tilted)), cfg)


def test_negative_task_reward_is_floored_so_penalties_never_pay():
    feet = FeetTimers(4)
    feet.reset(np.zeros(4, dtype=bool))
    feet.update(np.ones(4, dtype=bool), 0.01)  # four touchdowns after 0.01 s of air: airtime < 0
    cfg = R.RewardConfig(velocity_tracking=0.0, ee_pose_tracking=0.0)
    total, parts = R.Reward(cfg)(ctx_of(feet=feet))
    assert parts["airtime"] < 0 and total == 0.0


def test_curriculum_gate_needs_tracking_and_few_falls():
    gated = CurriculumConfig(gate_tracking=0.6, gate_fall_rate=0.05)
    assert passes_gate(gated, 0.7, 0.0)
    assert not passes_gate(gated, 0.5, 0.0)  # not tracking well enough
    assert not passes_gate(gated, 0.7, 0.1)  # falling too often
    assert not passes_gate(gated, None, None)  # no finished episodes yet
    paper = CurriculumConfig(gate_tracking=0.0, gate_fall_rate=1.0)
    assert passes_gate(paper, None, None)


def test_curriculum_object_advances_only_through_its_gate():
    cfg = CurriculumConfig(initial=0.3, decay=0.9)
    gated = Curriculum(cfg, gate=lambda s: s["ok"])
    assert gated.factor == pytest.approx(0.3)
    gated.advance({"ok": False})
    gated.advance({})  # no finished episodes yet
    assert gated.level == 0
    gated.advance({"ok": True})
    assert gated.level == 1 and gated.factor == pytest.approx(curriculum_factor(cfg, 1))
    ungated = Curriculum(cfg)  # the paper's schedule: every iteration
    for _ in range(3):
        ungated.advance({})
    assert ungated.level == 3
    legacy = Curriculum(cfg, level=None)  # a run saved before levels were: one per iteration so far
    legacy.start(iteration=7)
    assert legacy.level == 7
    assert Curriculum().factor == 1.0  # a stage without a curriculum


def test_velocity_kernel_width_comes_from_the_config():
    ctx = ctx_of(make_state(base_lin_vel=np.zeros(3)), make_cmd(vel=np.array([0.5, 0.0, 0.0])))  # ‖Δv‖² = 0.25
    assert R.velocity_tracking(ctx, sigma=0.25) == pytest.approx(math.exp(-1.0))
    for sigma in (0.25, 1.0):
        cfg = R.RewardConfig(velocity_sigma=sigma)
        _, parts = R.Reward(cfg)(ctx)
        assert parts["velocity_tracking"] == pytest.approx(cfg.velocity_tracking * math.exp(-0.25 / sigma))


# ---- reward declarations -------------------------------------------------------------------
def test_each_reward_term_is_one_config_field_with_its_function_group_and_params():
    cfg = R.RewardConfig()
    terms = R.declared_terms(cfg)
    names = [f.name for f in dataclasses.fields(cfg)]
    assert [n for n, _ in terms] == [n for n in names if n not in ("velocity_sigma", "ee_pose_sigma")]
    for name, t in terms:
        assert t.group in ("pos", "neg") and callable(t.func)
        assert all(f in names and f not in dict(terms) for f in t.params.values())  # parameters are plain fields
    assert dict(terms)["velocity_tracking"].params == {"sigma": "velocity_sigma"}
    # The weight is the field: ``--set env.rewards.torque=0`` switches the term off.
    set_key(cfg, "torque", "0")
    assert "torque" not in R.Reward(cfg).names


def test_a_term_added_later_keeps_artifact_ids_at_weight_zero():
    @dataclasses.dataclass
    class Extended(R.RewardConfig):
        extra_torque: float = R.term(R.torque, "neg", 0.0, added=True)

    assert id_dict(Extended()) == id_dict(R.RewardConfig())  # off by default: old ids stand
    assert id_dict(Extended(extra_torque=1e-4))["extra_torque"] == 1e-4
    assert R.Reward(Extended(extra_torque=1e-4)).names[-1] == "extra_torque"
    with pytest.raises(ValueError, match="weight 0"):
        R.term(R.torque, "neg", 1.0, added=True)
