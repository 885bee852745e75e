"""Double-buffered rollouts (pake.rl.rollout): the same transitions as SB3's serial loop."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import VecNormalize

from pake.rl.ppo_config import PPOConfig
from pake.rl.rollout import OverlappedPPO
from pake.rl.training import build_model
from pake.rl.vec_env import BatchedSubprocVecEnv

EPISODE = 7  # steps; a time-out (truncation), so rollouts cross bootstrapped episode ends


class CounterEnv(gym.Env):
    """Observations and rewards depend on the env index and the step count only, not on the
    actions, so a serial and a pipelined rollout see the same transitions."""

    observation_space = gym.spaces.Dict(
        {
            "actor": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "critic": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
        }
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, index: int):
        self.index, self.t = index, 0

    def _obs(self) -> dict:
        x = np.array([self.index, self.t, np.sin(self.t + self.index)], np.float32)
        return {"actor": x, "critic": np.append(x, self.t * self.index).astype(np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def set_curriculum(self, factor: float) -> None:
        """What a training run's callback sets every rollout (λ_c); the counter has none."""

    def step(self, action):
        self.t += 1
        reward = float(self.index + 0.1 * self.t)
        return self._obs(), reward, False, self.t >= EPISODE, {}


def _rollout(overlap: bool, normalize: bool, n_envs: int = 6, n_steps: int = 16):
    ppo = PPOConfig(
        n_envs=n_envs, n_workers=2, n_steps=n_steps, batch_size=n_envs * n_steps, pi=(8,), vf=(8,), overlap=overlap
    )
    venv = VecNormalize(
        BatchedSubprocVecEnv(CounterEnv, n_envs, 2), norm_obs=normalize, norm_reward=normalize, gamma=ppo.gamma
    )
    venv.seed(0)
    model = build_model(ppo, 0, venv, None)
    try:
        model.learn(n_envs * n_steps)  # one rollout (and one update, after the buffer is read below)
        return model, venv
    finally:
        venv.close()


@pytest.fixture(scope="module")
def raw():
    return {overlap: _rollout(overlap, normalize=False) for overlap in (False, True)}


def test_overlap_is_an_option_of_the_ppo_config(raw):
    assert type(raw[True][0]) is OverlappedPPO and type(raw[False][0]) is not OverlappedPPO


def test_pipelined_rollout_collects_the_serial_transitions(raw):
    (serial, _), (piped, _) = raw[False], raw[True]
    a, b = serial.rollout_buffer, piped.rollout_buffer
    assert np.array_equal(a.episode_starts, b.episode_starts)
    for key in ("actor", "critic"):
        assert np.array_equal(a.observations[key], b.observations[key])
    # rewards include the value bootstrap at each time-out, from the same (initial) critic
    np.testing.assert_allclose(a.rewards, b.rewards, rtol=1e-5)
    np.testing.assert_allclose(a.values, b.values, rtol=1e-5)
    assert serial.num_timesteps == piped.num_timesteps == 6 * 16
    assert len(serial.ep_info_buffer) == len(piped.ep_info_buffer) > 0  # episode statistics
    assert [e["r"] for e in serial.ep_info_buffer] == pytest.approx([e["r"] for e in piped.ep_info_buffer])


def test_pipelined_rollout_merges_the_normaliser_statistics():
    (serial, sv), (piped, pv) = (_rollout(overlap, normalize=True) for overlap in (False, True))
    for key in ("actor", "critic"):
        np.testing.assert_allclose(sv.obs_rms[key].mean, pv.obs_rms[key].mean, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(sv.obs_rms[key].var, pv.obs_rms[key].var, rtol=1e-6)
        assert sv.obs_rms[key].count == pv.obs_rms[key].count
    np.testing.assert_allclose(sv.ret_rms.var, pv.ret_rms.var, rtol=1e-6)
    np.testing.assert_allclose(sv.returns, pv.returns, rtol=1e-6)


def test_part_stepping_covers_every_env_once():
    venv = BatchedSubprocVecEnv(CounterEnv, 5, 2)
    try:
        parts = venv.part_indices
        assert sorted(np.concatenate(parts).tolist()) == list(range(5))
        assert all(len(p) for p in parts)
        venv.reset()
        for p, idx in enumerate(parts):
            venv.step_part_async(p, np.zeros((len(idx), 2), np.float32))
        for p, idx in enumerate(parts):
            obs, rewards, dones, infos = venv.step_part_wait(p)
            assert obs["actor"][:, 0].tolist() == idx.tolist() and np.all(obs["actor"][:, 1] == 1)
            assert rewards.tolist() == pytest.approx((idx + 0.1).tolist()) and len(infos) == len(idx)
    finally:
        venv.close()


def test_a_critic_warmup_trains_the_critic_alone_then_releases_the_actor(tmp_path):
    """``ppo.critic_warmup_steps``: the updates within the warm-up move the critic and leave the
    action distribution (trunk, action layer, log std) exactly as it started; the next moves it."""
    import copy

    from rich.progress import Progress

    from pake.rl.policy import actor_parameters
    from pake.rl.training import PPORunner, RunOutput

    n_envs, n_steps = 4, 8
    ppo = PPOConfig(
        n_envs=n_envs, n_workers=0, n_steps=n_steps, batch_size=n_envs * n_steps, pi=(8,), vf=(8,),
        ent_coef=0.01, critic_warmup_steps=2 * n_envs * n_steps, checkpoint_every=100,
    )  # fmt: skip
    venv = VecNormalize(BatchedSubprocVecEnv(CounterEnv, n_envs, 0), gamma=ppo.gamma)
    venv.seed(0)
    model = build_model(ppo, 0, venv, None)
    runner = PPORunner(model, ppo, RunOutput(tmp_path, Progress(disable=True)), episode_key="no episode statistics")

    def snapshot():
        actor = [p.detach().clone() for p in actor_parameters(model.policy)]
        return actor, copy.deepcopy(model.policy.mlp_extractor.value_net.state_dict())

    try:
        actor0, critic0 = snapshot()
        runner.learn(ppo.critic_warmup_steps, "warm-up")  # two rollouts, two updates
        actor1, critic1 = snapshot()
        runner.learn(n_envs * n_steps, "released", continues=True)
        actor2, _ = snapshot()
    finally:
        venv.close()
    assert all(torch.equal(a, b) for a, b in zip(actor0, actor1))
    assert any(not torch.equal(critic0[k], critic1[k]) for k in critic0)
    assert any(not torch.equal(a, b) for a, b in zip(actor1, actor2))
