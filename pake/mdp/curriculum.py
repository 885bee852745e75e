"""Curriculum factor λ_c (paper Sec. III-C.2/4): grows from λ_0 towards 1 over training
iterations as λ_c ← λ_c^d (the RaiSim-style schedule of Hwangbo et al. / Ji et al. 2022)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class CurriculumConfig:
    initial: float = 0.3  # λ_0
    # d: λ_c(k) = λ_0 ** (d ** k) after k curriculum levels. The paper's 0.997 is per iteration
    # of thousands of GPU envs; ours are 8192 steps each, so a level moves faster (0.3 → 0.95 in
    # ~300 levels = 2.5 M steps) but only when the gate below lets it (departure, documented).
    decay: float = 0.99
    # Performance gate (not in the paper): a PPO iteration raises the level k only while the
    # recent episodes track velocity (mean velocity-tracking kernel ≥ gate_tracking; standing
    # still scores 0.61 at the start ranges with σ = 0.25) and rarely fall (fall rate ≤
    # gate_fall_rate). Ungated, our ranges outgrew the policy and it learned to stand.
    # With a 10 % fall gate the level never left λ_0 in 1.3 M steps (falls stayed 12-16 %).
    # gate_tracking = 0 and gate_fall_rate = 1 give the paper's ungated schedule.
    gate_tracking: float = 0.65
    gate_fall_rate: float = 0.15


def curriculum_factor(cfg: CurriculumConfig, iteration: int) -> float:
    return cfg.initial ** (cfg.decay**iteration)


def passes_gate(cfg: CurriculumConfig, tracking: float | None, fall_rate: float | None) -> bool:
    """Whether the last iteration's statistics let the curriculum advance (no statistics yet:
    only an ungated curriculum advances)."""
    if cfg.gate_tracking <= 0.0 and cfg.gate_fall_rate >= 1.0:
        return True
    if tracking is None or fall_rate is None:
        return False
    return tracking >= cfg.gate_tracking and fall_rate <= cfg.gate_fall_rate


def range_growth(cfg: CurriculumConfig, lambda_c: float) -> float:
    """How far the command ranges have grown, u ∈ [0, 1], at curriculum factor λ_c (they widen with λ_c)."""
    return (lambda_c - cfg.initial) / (1.0 - cfg.initial) if cfg.initial < 1.0 else 1.0


class Curriculum:
    """The curriculum during a training run: its level k, the factor λ_c(k) it gives, and the
    gate that lets a PPO iteration raise k (none: every iteration does, the paper's schedule).
    Without a config (a stage with no curriculum) the factor is 1."""

    def __init__(
        self, cfg: CurriculumConfig | None = None, gate: Callable[[dict], bool] | None = None, level: int | None = 0
    ):
        self.cfg, self.gate = cfg, gate
        # None: a run from before the gate existed, which had advanced once per iteration; the
        # runner sets it from the iteration count at the start.
        self.level = level

    def start(self, iteration: int) -> None:
        if self.level is None:
            self.level = iteration

    @property
    def factor(self) -> float:
        return 1.0 if self.cfg is None else curriculum_factor(self.cfg, self.level or 0)

    def advance(self, summary: dict) -> None:
        """After an iteration with these episode statistics (empty: none ended yet)."""
        if self.gate is None or (summary and self.gate(summary)):
            self.level = (self.level or 0) + 1
