"""Concurrent state estimation (Ji et al. 2022): a small network that regresses a privileged
quantity (the base velocity) from the actor's observation, fitted on every rollout beside PPO,
whose estimate the actor reads as one more input.

The actor is proprioceptive (paper Sec. III-C.3) and the base velocity is in the critic's
observation only, so a steady drift of the base is invisible to it (docs/llc.md). The estimate
makes it visible. PPO's gradient never reaches the estimator (the actor reads it detached); its
own supervised loss trains it, on the rollout PPO has just collected.
"""

from __future__ import annotations

import torch
from torch import nn

ESTIMATED_BLOCK = "base_lin_vel"  # the critic's block the estimator regresses (pake/mdp/observations.py)


class StateEstimator(nn.Module):
    """MLP (ELU) from the actor's (normalised) observation to the estimated quantity, and where
    that quantity sits in the critic's (normalised) observation: ``target = (start, stop)``."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], target: tuple[int, int]):
        super().__init__()
        layers: list[nn.Module] = []
        for size in hidden:
            layers += [nn.Linear(in_dim, size), nn.ELU()]
            in_dim = size
        start, stop = target
        layers.append(nn.Linear(in_dim, stop - start))
        self.net = nn.Sequential(*layers)
        self.target = (int(start), int(stop))

    @property
    def out_dim(self) -> int:
        return self.target[1] - self.target[0]

    def forward(self, actor_obs: torch.Tensor) -> torch.Tensor:
        return self.net(actor_obs)

    def targets(self, critic_obs: torch.Tensor) -> torch.Tensor:
        return critic_obs[..., self.target[0] : self.target[1]]


class EstimatorFit:
    """Fits a :class:`StateEstimator` on (actor, critic) observation pairs with its optimiser
    (the policy's ``estimator_optimizer``, saved and resumed with it): ``epochs`` passes of
    shuffled minibatches. :meth:`fit` returns the mean squared error of the last pass."""

    def __init__(self, estimator: StateEstimator, optimizer: torch.optim.Optimizer, epochs: int, batch_size: int):
        self.estimator, self.optimizer = estimator, optimizer
        self.epochs, self.batch_size = epochs, batch_size

    def fit(self, actor_obs: torch.Tensor, critic_obs: torch.Tensor, generator: torch.Generator) -> float:
        x, y = actor_obs.reshape(-1, actor_obs.shape[-1]), self.estimator.targets(critic_obs)
        y = y.reshape(-1, y.shape[-1])
        n, last = len(x), 0.0
        for _ in range(self.epochs):
            order, total = torch.randperm(n, generator=generator), 0.0
            for start in range(0, n, self.batch_size):
                idx = order[start : start + self.batch_size]
                loss = nn.functional.mse_loss(self.estimator(x[idx]), y[idx])
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                total += loss.item() * len(idx)
            last = total / n
        return last
