"""The σ curriculum of UMI's EE reward: the kernel widths σ_p, σ_o shrink as tracking improves.

Umi-on-Legs (Ha et al. 2024) picks σ from a table keyed by the smoothed tracking error: the
smaller the error, the narrower the kernel (its released ``world_pos_reaching`` task config:
position errors 1.0 / 0.8 / 0.5 / 0.4 / 0.2 / 0.1 m → σ_p 1.0 / 0.5 / 0.1 / 0.05 / 0.01 / 0.005 m²,
orientation errors 1.0 / 0.8 / 0.6 / 0.2 rad → σ_o 4.0 / 2.0 / 1.0 / 0.5 rad). Here (our choice)
the two tables are merged into one ladder of levels, climbed at most one level per PPO iteration
and never descended: level 0 is the reward config's σ (UMI's initial level), and the run moves
from level k to k + 1 after an iteration in which the recent episodes' mean settled EE errors
(the trainer's window of 200 episodes) are below level k + 1's two gates, once it has spent
``min_iterations`` iterations at level k. Since the gates fall from level to level, a run whose
errors are already small climbs one level per iteration to where UMI's table would put it at
once. The level is the trainer's curriculum level, which it checkpoints and logs (the learning
curve's ``curriculum`` column), so a resumed run continues at its level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pake import ranges
from pake.mdp.curriculum import Curriculum

# Level k ≥ 1: (σ_p [m²], σ_o [rad], enter below this mean position error [m], and below this
# mean orientation error [rad]). Umi-on-Legs, Ha et al. 2024 (released config): each σ is UMI's
# for its error threshold; pairing a position entry with the orientation entry of the smallest
# threshold at or above it is our choice (UMI keeps two independent ladders).
UMI_SIGMA_LEVELS: tuple[tuple[float, float, float, float], ...] = (
    (0.5, 2.0, 0.8, 0.8),
    (0.1, 1.0, 0.5, 0.6),
    (0.05, 1.0, 0.4, 0.6),
    (0.01, 0.5, 0.2, 0.2),
    (0.005, 0.5, 0.1, 0.2),
)
# PPO iterations at a level before the next may be entered (our choice): at the local profile
# about 40 episodes end in 5 iterations, so that the window holds some at the new σ.
MIN_LEVEL_ITERATIONS = 5


@dataclass
class SigmaCurriculum:
    levels: tuple[tuple[float, float, float, float], ...] = UMI_SIGMA_LEVELS
    min_iterations: int = MIN_LEVEL_ITERATIONS

    def validate(self, key: str) -> None:
        """Every σ and gate positive: a zero σ divides by zero, a zero gate is never met."""
        for k, level in enumerate(self.levels):
            for name, value in zip(("sigma_pos", "sigma_orn", "gate_pos", "gate_orn"), level):
                ranges.positive(f"{key}.levels[{k}].{name}", value)
        ranges.at_least(f"{key}.min_iterations", self.min_iterations, 1)


def sigmas(cfg: SigmaCurriculum, start: tuple[float, float], level: int) -> tuple[float, float]:
    """(σ_p, σ_o) at ``level``: ``start`` (the reward config's) at level 0, else the ladder's,
    its last level beyond the top."""
    if level <= 0 or not cfg.levels:
        return start
    sigma_pos, sigma_orn, _, _ = cfg.levels[min(level, len(cfg.levels)) - 1]
    return sigma_pos, sigma_orn


def top_level(cfg: SigmaCurriculum) -> int:
    return len(cfg.levels)


def sigma_gate(cfg: SigmaCurriculum, level: int, summary: dict) -> bool:
    """Whether recent episodes (the trainer's summary: mean settled errors ``err_ee_pos`` [m] and
    ``err_ee_ori`` [rad]) let the curriculum move from ``level`` to ``level + 1``: there is a next
    level and both errors are below its gates (no settled episode yet: no)."""
    if level >= top_level(cfg):
        return False
    pos, orn = summary.get("err_ee_pos", math.nan), summary.get("err_ee_ori", math.nan)
    _, _, gate_pos, gate_orn = cfg.levels[level]
    return bool(pos < gate_pos and orn < gate_orn)  # False for NaN


class SigmaLevels(Curriculum):
    """The trainer's curriculum for UMI: its level is the σ level, and its factor, what the envs'
    ``set_curriculum`` receives each iteration, the level as a float."""

    def __init__(self, cfg: SigmaCurriculum, level: int = 0):
        super().__init__(None, None, level)
        self.sigma = cfg
        self.dwell = 0  # iterations at the current level (a resumed run counts afresh)

    @property
    def factor(self) -> float:
        return float(self.level or 0)

    def advance(self, summary: dict) -> None:
        level = self.level or 0
        self.dwell += 1
        if self.dwell >= self.sigma.min_iterations and sigma_gate(self.sigma, level, summary):
            self.level, self.dwell = level + 1, 0
