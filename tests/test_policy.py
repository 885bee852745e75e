"""The asymmetric actor-critic's initialisation (pake/rl/policy.py)."""

from __future__ import annotations

import torch
from gymnasium import spaces

from pake.rl.policy import AsymmetricActorCriticPolicy, zero_mean_actions

OBS = spaces.Dict({"actor": spaces.Box(-10, 10, (40,)), "critic": spaces.Box(-10, 10, (60,))})
ACTIONS = spaces.Box(-3, 3, (12,))


def policy() -> AsymmetricActorCriticPolicy:
    torch.manual_seed(0)
    return AsymmetricActorCriticPolicy(OBS, ACTIONS, lambda _: 1e-4, pi=(64, 32), vf=(64, 32), log_std_init=-2.0)


def test_zero_mean_actions_makes_the_untrained_mean_zero_in_every_state():
    """The HLC starts at z = 0 (stages/train_hlc.py): without it the default init's mean action
    depends on the state and is far from 0; with it the mean is exactly 0 and the std untouched."""
    obs = {"actor": torch.randn(500, 40), "critic": torch.randn(500, 60)}
    p = policy()
    with torch.no_grad():
        assert p._predict(obs, deterministic=True).pow(2).mean().sqrt() > 0.05
        std = p.get_distribution(obs).distribution.stddev.clone()
    zero_mean_actions(p)
    with torch.no_grad():
        assert torch.equal(p._predict(obs, deterministic=True), torch.zeros(500, 12))
        assert torch.equal(p.get_distribution(obs).distribution.stddev, std)
