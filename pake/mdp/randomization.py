"""Per-episode domain randomisation (paper Sec. III-C.5): ground friction, joint friction and
observation noise, each from a clipped normal distribution."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RandomizationConfig:
    ground_friction: tuple[float, float, float, float] = (0.8, 0.25, 0.3, 1.5)  # mean, std, lo, hi
    joint_friction: tuple[float, float, float, float] = (0.0, 0.3, 0.0, 0.6)  # N·m, |·| of the normal
    obs_noise_scale: tuple[float, float, float, float] = (1.0, 0.3, 0.5, 1.5)  # × the base noise std


@dataclass
class EpisodeRandomization:
    ground_friction: float
    joint_friction: np.ndarray
    obs_noise_scale: float


def _clipped_normal(rng: np.random.Generator, spec: tuple[float, float, float, float], size=None):
    mean, std, lo, hi = spec
    return np.clip(np.abs(rng.normal(mean, std, size)) if mean == 0.0 else rng.normal(mean, std, size), lo, hi)


def sample_randomization(rng: np.random.Generator, cfg: RandomizationConfig, n_joints: int) -> EpisodeRandomization:
    return EpisodeRandomization(
        ground_friction=float(_clipped_normal(rng, cfg.ground_friction)),
        joint_friction=_clipped_normal(rng, cfg.joint_friction, n_joints),
        obs_noise_scale=float(_clipped_normal(rng, cfg.obs_noise_scale)),
    )
