"""Moving partial references for LLC pretraining (pake/mdp/reference_motion.py): the path holds,
eases and stays in the reference ranges, its EE targets are its FK, a move through the body is
redrawn, the env applies it step by step, and at ``moving_prob = 0`` nothing changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pake.config import id_dict
from pake.errors import PakeError
from pake.kinematics import PartialChain
from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.mdp.commands import CommandRanges, CommandSampler
from pake.mdp.reference_motion import ease, sample_motion
from pake.robot import load_spec

SPEC = load_spec()
CHAIN = PartialChain.from_spec(SPEC)
DT = 0.01


def uniform_reference(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(SPEC.ref_low, SPEC.ref_high)


def test_ease_starts_and_ends_at_rest():
    s = np.linspace(0.0, 1.0, 101)
    e = ease(s)
    assert e[0] == 0.0 and e[-1] == pytest.approx(1.0) and np.all(np.diff(e) >= 0.0)
    speed = np.diff(e) / np.diff(s)
    assert speed[0] < 0.05 and speed[-1] < 0.05 and speed.max() == pytest.approx(np.pi / 2, rel=1e-3)


def test_a_motion_holds_then_eases_through_waypoints_within_the_ranges():
    rng = np.random.default_rng(3)
    start = uniform_reference(rng)
    m = sample_motion(rng, start, uniform_reference, CHAIN, 1000, DT, (0.05, 3.0), (0.0, 2.0), n_torso=3)
    assert m.refs.shape == (1001, SPEC.ref_dim) and m.poses.shape == (1001, 7)
    np.testing.assert_array_equal(m.refs[0], start)
    assert np.all(m.refs >= SPEC.ref_low - 1e-12) and np.all(m.refs <= SPEC.ref_high + 1e-12)  # convex moves
    step = np.abs(np.diff(m.refs, axis=0)).max(axis=1)
    assert (step == 0.0).any() and (step > 0.0).any()  # both holds and moves
    # A move of n steps changes a coordinate by at most (π / 2)·Δ / n per step: no jump beyond
    # the shortest move's (0.05 s = 5 steps) over the whole range.
    assert step.max() <= np.pi / 2 * np.max(SPEC.ref_high - SPEC.ref_low) / 5 + 1e-9
    with torch.no_grad():
        np.testing.assert_allclose(m.poses, CHAIN.pose(torch.as_tensor(m.refs)).numpy())
    np.testing.assert_array_equal(m.at(5000)[0], m.refs[-1])  # past the end: the last reference


def test_a_move_through_the_body_is_redrawn_and_the_reference_holds_if_none_is_clear():
    rng = np.random.default_rng(0)
    start = uniform_reference(rng)
    always = sample_motion(
        rng,
        start,
        uniform_reference,
        CHAIN,
        300,
        DT,
        (0.1, 0.2),
        (0.0, 0.1),
        in_body=lambda arm: np.ones(len(arm), bool),
    )
    np.testing.assert_array_equal(always.refs, np.broadcast_to(start, always.refs.shape))
    calls = []

    def second_draw_clear(arm: np.ndarray) -> np.ndarray:
        calls.append(len(arm))
        return np.full(len(arm), len(calls) % 2 == 1)  # every other move is "in the body"

    moved = sample_motion(
        rng, start, uniform_reference, CHAIN, 300, DT, (0.1, 0.2), (0.0, 0.1), in_body=second_draw_clear
    )
    assert len(calls) >= 2 and np.abs(np.diff(moved.refs, axis=0)).max() > 0.0


def test_the_env_applies_a_moving_reference_step_by_step():
    cfg = LLCEnvConfig(episode_s=1.0, settle_s=0.2)
    cfg.commands = dataclasses.replace(
        cfg.commands, moving_prob=1.0, moving_move_s=(0.05, 0.2), moving_hold_s=(0.0, 0.1)
    )
    env = LLCEnv(SPEC, cfg)
    env.reset(seed=1)
    motion = env.motions[0]
    assert motion is not None
    np.testing.assert_allclose(env.cmd.reference[0], motion.refs[0])
    zero = np.zeros(env.action_space.shape)
    for t in range(1, 40):
        obs, *_ = env.step(zero)
        ref, pose = motion.at(t)
        np.testing.assert_allclose(env.cmd.reference[0], ref)  # what the next step tracks
        np.testing.assert_allclose(env.cmd.ee_pos[0], pose[:3])
        np.testing.assert_allclose(env.q_target[0, env.n_legs :], ref[3:])  # the arm's PD targets
    assert np.ptp(motion.refs[:40], axis=0).max() > 0.0
    # Given commands (the system env, eval-llc) are never moved.
    env.reset_env(0, seed=1, options={"commands": env.cmd.row(0)})
    assert env.motions[0] is None
    env.close()


def test_at_moving_prob_zero_the_commands_and_the_random_stream_are_unchanged():
    sampler = CommandSampler(SPEC, CommandRanges(arm_uniform_prob=0.5))
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    cmd = sampler.sample(a, 1.0)
    assert sampler.motion(a, 1.0, cmd, 100, DT) is None
    ref = sampler.sample(b, 1.0).reference
    np.testing.assert_array_equal(cmd.reference, ref)
    assert a.random() == b.random()  # no draw was spent
    assert "moving_prob" not in id_dict(CommandRanges())  # artifact ids unchanged


def test_moving_settings_are_range_checked():
    with pytest.raises(PakeError, match=r"env.commands.moving_prob"):
        CommandRanges(moving_prob=1.5).validate("env.commands")
    with pytest.raises(PakeError, match=r"env.commands.moving_move_s\[0\]"):
        CommandRanges(moving_move_s=(0.0, 1.0)).validate("env.commands")
    with pytest.raises(PakeError, match=r"env.commands.moving_hold_s\[1\]"):
        CommandRanges(moving_hold_s=(1.0, 0.5)).validate("env.commands")
