"""Asymmetric actor-critic for SB3 PPO (paper Sec. III-C.1, Brakel et al. 2022): the actor sees
only the proprioceptive ``actor`` observation, the critic the privileged ``critic`` one."""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from pake.rl.estimator import StateEstimator


class SelectKey(BaseFeaturesExtractor):
    """Passes one entry of a dict observation through unchanged."""

    def __init__(self, observation_space: spaces.Dict, key: str = "actor"):
        super().__init__(observation_space, features_dim=_dim(observation_space[key]))
        self.key = key

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return observations[self.key]


def _dim(space: spaces.Space) -> int:
    """The size of a flat (Box) observation."""
    if space.shape is None:
        raise TypeError(f"{space}: expected a flat observation space")
    return int(space.shape[0])


def mlp(in_dim: int, sizes: tuple[int, ...], activation: type[nn.Module] = nn.ELU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in sizes:
        layers += [nn.Linear(in_dim, size), activation()]
        in_dim = size
    return nn.Sequential(*layers)


class AsymmetricMlpExtractor(nn.Module):
    """Separate actor and critic trunks on different inputs (what SB3 calls the mlp_extractor).
    With an ``estimator`` (:mod:`pake.rl.estimator`), the actor's trunk reads its observation
    and the estimator's output on it, detached: PPO's gradient does not train the estimator."""

    def __init__(
        self,
        actor_dim: int,
        critic_dim: int,
        pi: tuple[int, ...],
        vf: tuple[int, ...],
        estimator: StateEstimator | None = None,
    ):
        super().__init__()
        self.estimator = estimator
        self.policy_net = mlp(actor_dim + (estimator.out_dim if estimator else 0), pi)
        self.value_net = mlp(critic_dim, vf)
        self.latent_dim_pi, self.latent_dim_vf = pi[-1], vf[-1]

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        if self.estimator is not None:
            features = torch.cat((features, self.estimator(features).detach()), dim=-1)
        return self.policy_net(features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.value_net(features)


class AsymmetricActorCriticPolicy(ActorCriticPolicy):
    """Actor [256, 128] on ``actor``, critic [512, 256, 128] on ``critic`` (Sec. III-C.1), ELU."""

    def __init__(
        self, observation_space, action_space, lr_schedule, pi=(256, 128), vf=(512, 256, 128), estimator=None, **kwargs
    ):
        self._pi, self._vf = tuple(pi), tuple(vf)
        # {"hidden": sizes, "target": [start, stop] of the estimated block in the critic's
        # observation, "learning_rate": its Adam's}, or None (pake.rl.estimator)
        self._estimator = dict(estimator) if estimator else None
        kwargs.setdefault("ortho_init", False)  # legged_gym / Isaac Lab practice
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            features_extractor_class=SelectKey,
            features_extractor_kwargs={"key": "actor"},
            share_features_extractor=False,
            **kwargs,
        )
        self.vf_features_extractor = SelectKey(observation_space, "critic")

    def _build(self, lr_schedule) -> None:
        """SB3's networks and optimiser; with an estimator, PPO's optimiser leaves its weights to
        the estimator's own Adam (:class:`~pake.rl.estimator.EstimatorFit` steps it)."""
        super()._build(lr_schedule)
        extractor = self.mlp_extractor
        assert isinstance(extractor, AsymmetricMlpExtractor)
        self.estimator_optimizer: torch.optim.Optimizer | None = None
        if extractor.estimator is not None and self._estimator is not None:
            own = {id(p) for p in extractor.estimator.parameters()}
            ppo = [p for p in self.parameters() if id(p) not in own]
            opt_class = self.optimizer_class  # SB3's own call: its optimiser classes all take lr
            self.optimizer = opt_class(ppo, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
            self.estimator_optimizer = torch.optim.Adam(
                extractor.estimator.parameters(), lr=self._estimator["learning_rate"]
            )

    def _build_mlp_extractor(self) -> None:
        obs = self.observation_space
        assert isinstance(obs, spaces.Dict)
        # SB3 annotates mlp_extractor as its MlpExtractor, but any module with latent_dim_pi/_vf and
        # forward_actor/_critic serves (SB3's custom-policy docs build one the same way).
        actor_dim = _dim(obs["actor"])
        e = self._estimator
        estimator = StateEstimator(actor_dim, tuple(e["hidden"]), tuple(e["target"])) if e else None
        self.mlp_extractor = AsymmetricMlpExtractor(  # type: ignore[assignment]
            actor_dim, _dim(obs["critic"]), self._pi, self._vf, estimator
        )


def state_estimator(policy) -> tuple[StateEstimator, torch.optim.Optimizer] | None:
    """The policy's state estimator and its optimiser, or None where it has none."""
    extractor = getattr(policy, "mlp_extractor", None)
    estimator = getattr(extractor, "estimator", None)
    optimizer = getattr(policy, "estimator_optimizer", None)
    if isinstance(estimator, StateEstimator) and optimizer is not None:
        return estimator, optimizer
    return None


def actor_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """What PPO's update moves in the action distribution: the actor's trunk, its action layer
    and the log std (not a state estimator, which has its own optimiser and target)."""
    extractor = policy.mlp_extractor
    trunk = extractor.policy_net if isinstance(extractor, AsymmetricMlpExtractor) else extractor
    params = [*trunk.parameters(), *policy.action_net.parameters()]
    log_std = getattr(policy, "log_std", None)
    return params + ([log_std] if isinstance(log_std, nn.Parameter) else [])


def hold_actor(policy: ActorCriticPolicy, held: bool) -> None:
    """Hold (or release) the action distribution: held, PPO's update trains the critic alone,
    since parameters without a gradient are skipped by Adam and add nothing to the clip norm."""
    for param in actor_parameters(policy):
        param.requires_grad_(not held)


def zero_mean_actions(policy: ActorCriticPolicy) -> None:
    """Start the action layer at zero: the mean action is 0 in every state, the std unchanged.
    PyTorch's default init (SB3 keeps it without ``ortho_init``) gives a state-dependent mean of
    rms ≈ 0.16 instead, which for the HLC is a latent far enough from z = 0 to cost falls."""
    with torch.no_grad():
        for param in policy.action_net.parameters():  # weight and bias
            param.zero_()
