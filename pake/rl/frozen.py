"""A trained policy (LLC or HLC) as a callable: the actor plus the observation normaliser saved
with it, frozen — for evaluation, rendering and as the inner controller of the other one.
Loaded from safetensors + JSON (:mod:`pake.rl.policy_io`): loading runs no code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pake.rl.policy_io import load_actor


class FrozenPolicy:
    """Maps (batched or single) dict observations to actions, deterministically by default.

    ``policy`` is an SB3 actor-critic policy module and ``normalizer`` anything with
    ``normalize_obs`` (a saved :class:`~pake.rl.policy_io.ObsNormalizer`, or a live VecNormalize)."""

    def __init__(self, policy, normalizer):
        self.policy, self.normalizer = policy, normalizer
        self.policy.set_training_mode(False)

    @classmethod
    def load(cls, directory: str | Path) -> FrozenPolicy:
        policy, normalizer, _ = load_actor(Path(directory))
        return cls(policy, normalizer)

    def __call__(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        single = obs["actor"].ndim == 1
        batch = {k: (v[None] if single else v) for k, v in obs.items()}
        norm = self.normalizer.normalize_obs(batch)
        with torch.no_grad():
            action, _ = self.policy.predict(norm, deterministic=deterministic)
        return action[0] if single else action
