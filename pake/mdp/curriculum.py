"""Curriculum factor λ_c (paper Sec. III-C.2/4): grows from λ_0 towards 1 over training
iterations as λ_c ← λ_c^d (the RaiSim-style schedule of Hwangbo et al. / Ji et al. 2022)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CurriculumConfig:
    initial: float = 0.3  # λ_0
    decay: float = 0.997  # d: λ_c(k) = λ_0 ** (d ** k) after k PPO iterations


def curriculum_factor(cfg: CurriculumConfig, iteration: int) -> float:
    return cfg.initial ** (cfg.decay**iteration)


def progress(cfg: CurriculumConfig, factor: float) -> float:
    """Command-range progress u ∈ [0, 1] of a curriculum factor."""
    return (factor - cfg.initial) / (1.0 - cfg.initial) if cfg.initial < 1.0 else 1.0
