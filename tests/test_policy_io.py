"""Policies on disk as safetensors + JSON: a round trip reproduces the live policy exactly, a
training continues from the saved state, and no pickle is ever read."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from gymnasium import spaces
from helpers import Payload

from pake.errors import PakeError
from pake.rl.frozen import FrozenPolicy
from pake.rl.policy_io import POLICY_JSON, POLICY_TENSORS, TRAINING_TENSORS, load_actor, save_policy
from pake.rl.ppo_config import PPOConfig


class _Env:
    """A tiny dict-observation env for SB3 (no simulator): enough to build and train a PPO."""

    def __init__(self):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = spaces.Dict(
                {
                    "actor": spaces.Box(-np.inf, np.inf, (5,), np.float32),
                    "critic": spaces.Box(-np.inf, np.inf, (7,), np.float32),
                }
            )
            action_space = spaces.Box(-4.0, 4.0, (3,), np.float32)

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                return self._obs(), {}

            def _obs(self):
                return {
                    k: self.np_random.normal(2.0, 3.0, s.shape).astype(np.float32)
                    for k, s in self.observation_space.items()
                }

            def step(self, action):
                return self._obs(), float(-np.sum(np.square(action))), False, False, {}

            def critic_slice(self, name):
                """Where a state estimator's target sits in the critic vector (as LLCEnv has it)."""
                return (2, 5)

        self.cls = Env


def make_model(seed: int = 0, **ppo_overrides):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from pake.rl.training import build_model

    env_cls = _Env().cls
    venv = VecNormalize(DummyVecEnv([env_cls, env_cls]), norm_obs=True, norm_reward=True, clip_obs=10.0)
    ppo = PPOConfig(n_envs=2, n_steps=32, batch_size=32, n_epochs=2, pi=(16, 8), vf=(16, 8), **ppo_overrides)
    return build_model(ppo, seed, venv, None), venv, ppo


def assert_same_weights(a, b) -> None:
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(x, y), k


def assert_same_optimizer_state(a, b) -> None:
    """Every state tensor (step, Adam's moments) of optimiser ``a`` equals ``b``'s."""
    saved, loaded = a.state_dict(), b.state_dict()
    for i, entry in saved["state"].items():
        for name, value in entry.items():
            assert torch.equal(value, loaded["state"][i][name]), (i, name)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    model, venv, ppo = make_model()
    model.learn(128)
    d = tmp_path_factory.mktemp("policy")
    save_policy(model, venv, d, training=True)
    return model, venv, ppo, d


def test_saved_policy_acts_exactly_as_the_live_one(trained):
    model, venv, _, d = trained
    frozen, live = FrozenPolicy.load(d), FrozenPolicy(model.policy, venv)
    rng = np.random.default_rng(1)
    obs = {
        "actor": rng.normal(2, 3, (64, 5)).astype(np.float32),
        "critic": rng.normal(2, 3, (64, 7)).astype(np.float32),
    }
    np.testing.assert_array_equal(frozen(obs), live(obs))
    one = {k: v[0] for k, v in obs.items()}
    np.testing.assert_array_equal(frozen(one), live(one))


def test_inference_part_holds_no_critic_and_training_part_is_optional(trained, tmp_path):
    model, venv, _, d = trained
    from safetensors.torch import load_file

    assert not any(k.startswith(("mlp_extractor.value_net", "value_net")) for k in load_file(str(d / POLICY_TENSORS)))
    save_policy(model, venv, tmp_path, training=False)
    assert not (tmp_path / TRAINING_TENSORS).exists()
    load_actor(tmp_path)  # inference needs nothing else


def test_a_training_continues_from_the_saved_state(trained):
    from pake.rl.training import resume_model

    model, venv, ppo, d = trained
    _, venv2, _ = make_model(seed=5)
    again = resume_model(d, venv2, None, ppo, seed=5)
    assert again.num_timesteps == model.num_timesteps
    assert_same_weights(model.policy, again.policy)
    assert_same_optimizer_state(model.policy.optimizer, again.policy.optimizer)
    np.testing.assert_array_equal(venv.obs_rms["actor"].mean, venv2.obs_rms["actor"].mean)
    assert venv.ret_rms.var == venv2.ret_rms.var and venv.obs_rms["critic"].count == venv2.obs_rms["critic"].count
    again.learn(64, reset_num_timesteps=False)  # and it trains on


def test_pickle_payloads_beside_a_policy_are_never_read(trained, tmp_path):
    """Old-format files carrying a payload (vecnormalize.pkl, policy.zip) beside a valid policy
    are ignored; alone, they are refused with one line. The marker file is never created."""
    import shutil

    _, _, _, d = trained
    marker = tmp_path / "pwned"
    policy = tmp_path / "p"
    shutil.copytree(d, policy)
    for name in ("vecnormalize.pkl", "policy.zip"):
        (policy / name).write_bytes(pickle.dumps(Payload(marker)))
    FrozenPolicy.load(policy)
    assert not marker.exists()
    for name in (POLICY_JSON, POLICY_TENSORS, TRAINING_TENSORS):
        (policy / name).unlink()
    with pytest.raises(PakeError, match="old pickle-based format"):
        FrozenPolicy.load(policy)
    assert not marker.exists()


def test_damaged_files_are_one_line_errors(trained, tmp_path):
    import shutil

    _, _, _, d = trained
    shutil.copytree(d, tmp_path / "p")
    p = tmp_path / "p"
    (p / POLICY_TENSORS).write_bytes(b"\x00" * 64)
    with pytest.raises(PakeError, match="cannot read policy.safetensors"):
        FrozenPolicy.load(p)
    shutil.copy2(d / POLICY_TENSORS, p / POLICY_TENSORS)
    meta = json.loads((p / POLICY_JSON).read_text())
    meta["net"]["pi"] = [32, 8]
    (p / POLICY_JSON).write_text(json.dumps(meta))
    with pytest.raises(PakeError, match="do not fit the network"):
        FrozenPolicy.load(p)


def test_gsde_noise_is_held_between_redraws_and_its_policy_round_trips(tmp_path):
    """With ``use_sde`` the exploration noise is a fixed linear map of the actor's features until
    it is redrawn (so the same observation gets the same noisy action), and the saved policy,
    whose log_std is a (features × actions) matrix, loads for inference and for training."""
    from pake.rl.training import resume_model

    model, venv, ppo = make_model(use_sde=True, sde_sample_freq=4)
    model.learn(128)
    policy = model.policy
    assert policy.log_std.shape == (8, 3)
    obs = {
        k: torch.as_tensor(np.random.default_rng(2).normal(0, 1, (2, n)), dtype=torch.float32)
        for k, n in (("actor", 5), ("critic", 7))
    }
    policy.reset_noise(2)
    with torch.no_grad():
        a1, a2 = policy(obs)[0], policy(obs)[0]
        policy.reset_noise(2)
        a3 = policy(obs)[0]
        mean = policy.get_distribution(obs).mode()
    assert torch.equal(a1, a2) and not torch.equal(a1, a3) and not torch.equal(a1, mean)
    save_policy(model, venv, tmp_path, training=True)
    assert json.loads((tmp_path / POLICY_JSON).read_text())["net"]["sde"] is True
    frozen = FrozenPolicy.load(tmp_path)
    np.testing.assert_array_equal(
        frozen({k: v.numpy() for k, v in obs.items()}),
        FrozenPolicy(policy, venv)({k: v.numpy() for k, v in obs.items()}),
    )
    _, venv2, _ = make_model(seed=3, use_sde=True, sde_sample_freq=4)
    again = resume_model(tmp_path, venv2, None, ppo, seed=3)
    assert torch.equal(again.policy.log_std, policy.log_std)


def test_gsde_sample_frequency_is_checked():
    with pytest.raises(PakeError, match="sde_sample_freq=0"):
        PPOConfig(use_sde=True, sde_sample_freq=0).validate("hlc_ppo")


# ---- the state estimator (pake.rl.estimator) ------------------------------------------------
def _obs(n: int, seed: int = 2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"actor": rng.normal(2, 3, (n, 5)).astype(np.float32), "critic": rng.normal(2, 3, (n, 7)).astype(np.float32)}


def test_the_actor_reads_the_estimate_detached_and_ppo_leaves_the_estimator_alone():
    model, _, _ = make_model(estimator=(16,))
    policy = model.policy
    est = policy.mlp_extractor.estimator
    assert est.target == (2, 5) and policy.mlp_extractor.policy_net[0].in_features == 5 + 3
    ppo_params = {id(p) for g in policy.optimizer.param_groups for p in g["params"]}
    assert not ppo_params & {id(p) for p in est.parameters()}
    assert {id(p) for p in policy.estimator_optimizer.param_groups[0]["params"]} == {id(p) for p in est.parameters()}
    x = torch.as_tensor(_obs(8)["actor"])
    policy.mlp_extractor.forward_actor(x).sum().backward()
    assert all(p.grad is None for p in est.parameters())  # detached: PPO's loss cannot train it
    before = policy.mlp_extractor.forward_actor(x).detach()
    with torch.no_grad():
        est.net[-1].bias.add_(1.0)
    assert not torch.equal(before, policy.mlp_extractor.forward_actor(x))  # the actor does read it


def test_the_estimator_fit_learns_its_target():
    from pake.rl.estimator import EstimatorFit, StateEstimator

    torch.manual_seed(0)
    est = StateEstimator(5, (32,), (2, 5))
    x = torch.randn(4096, 5)
    w = torch.randn(5, 3)
    critic = torch.zeros(4096, 7)
    critic[:, 2:5] = x @ w
    fit = EstimatorFit(est, torch.optim.Adam(est.parameters(), lr=3e-3), epochs=1, batch_size=256)
    g = torch.Generator().manual_seed(0)
    first = fit.fit(x, critic, g)
    for _ in range(20):
        last = fit.fit(x, critic, g)
    assert last < 0.05 * first


def test_a_policy_without_an_estimator_continues_with_one_acting_as_it_was(trained, tmp_path):
    from pake.rl.training import resume_model

    model, venv, _, d = trained
    _, venv2, ppo = make_model(seed=5, estimator=(16,))
    widened = resume_model(d, venv2, None, ppo, seed=5)
    obs = _obs(64)
    np.testing.assert_allclose(
        FrozenPolicy(widened.policy, venv2)(obs), FrozenPolicy(model.policy, venv)(obs), atol=1e-6
    )
    assert widened.num_timesteps == model.num_timesteps
    widened.learn(64, reset_num_timesteps=False)  # and it trains on, its optimiser state widened too


def test_an_estimator_policy_round_trips_for_inference_and_training(tmp_path):
    from pake.rl.training import resume_model

    model, venv, ppo = make_model(estimator=(16,))
    model.learn(64)
    est = model.policy.mlp_extractor.estimator
    loss = torch.nn.functional.mse_loss(est(torch.randn(32, 5)), torch.randn(32, 3))
    model.policy.estimator_optimizer.zero_grad()
    loss.backward()
    model.policy.estimator_optimizer.step()  # give its Adam a state to save
    save_policy(model, venv, tmp_path, training=True)
    obs = _obs(16)
    np.testing.assert_array_equal(FrozenPolicy.load(tmp_path)(obs), FrozenPolicy(model.policy, venv)(obs))
    _, venv2, _ = make_model(seed=3, estimator=(16,))
    again = resume_model(tmp_path, venv2, None, ppo, seed=3)
    assert_same_weights(model.policy, again.policy)
    assert_same_optimizer_state(model.policy.estimator_optimizer, again.policy.estimator_optimizer)


def test_the_deployed_policy_graph_runs_the_estimator_as_the_torch_policy_does(tmp_path):
    from pake.deploy.export import PolicyGraph

    model, venv, _ = make_model(estimator=(16,))
    model.learn(64)
    with torch.no_grad():
        model.policy.mlp_extractor.estimator.net[-1].bias.add_(0.5)  # an estimate the actor depends on
    save_policy(model, venv, tmp_path, training=False)
    frozen = FrozenPolicy.load(tmp_path)
    graph = PolicyGraph(frozen, lambda a: a)
    obs = _obs(32)
    with torch.no_grad():
        action, _ = graph(torch.as_tensor(obs["actor"]))
    np.testing.assert_allclose(action.numpy(), frozen(obs), atol=1e-6)
