"""A trained policy (LLC or HLC) as a callable: the SB3 actor plus the observation normaliser
saved with it, frozen — for evaluation, rendering and as the inner controller of the other one."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch

from pake.errors import PakeError

POLICY_FILE = "policy.zip"
NORMALIZER_FILE = "vecnormalize.pkl"


class FrozenPolicy:
    """Maps (batched or single) dict observations to leg actions, deterministically by default."""

    def __init__(self, model, normalizer):
        self.model, self.normalizer = model, normalizer
        self.model.policy.set_training_mode(False)

    @classmethod
    def load(cls, directory: str | Path) -> FrozenPolicy:
        from stable_baselines3 import PPO

        d = Path(directory)
        for name in (POLICY_FILE, NORMALIZER_FILE):
            if not (d / name).is_file():
                raise PakeError(f"policy {d}: missing {name}")
        with open(d / NORMALIZER_FILE, "rb") as f:
            normalizer = pickle.load(f)
        normalizer.training = False
        return cls(PPO.load(d / POLICY_FILE, device="cpu"), normalizer)

    def __call__(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        single = obs["actor"].ndim == 1
        batch = {k: (v[None] if single else v) for k, v in obs.items()}
        norm = self.normalizer.normalize_obs(batch)
        with torch.no_grad():
            action, _ = self.model.policy.predict(norm, deterministic=deterministic)
        return action[0] if single else action
