"""Terminations: a fall ends the episode (terminal); the time limit is a truncation that PPO
bootstraps (paper Sec. III-C; SB3 reads gymnasium's ``truncated``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pake.mdp.context import StepContext


@dataclass
class TerminationConfig:
    fall_contact_links: tuple[str, ...] = (
        "trunk",
        "FR_upper",
        "FL_upper",
        "RR_upper",
        "RL_upper",
    )  # trunk / thigh ground contact
    min_height: float = 0.18  # m
    max_tilt: float = 1.0  # rad between the base z axis and the world z axis


def tilt(ctx: StepContext) -> float:
    return math.acos(max(-1.0, min(1.0, ctx.r_base_w[2, 2])))


def fallen(ctx: StepContext, cfg: TerminationConfig) -> bool:
    return ctx.state.fall_contact or ctx.height < cfg.min_height or tilt(ctx) > cfg.max_tilt
