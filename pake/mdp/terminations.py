"""Terminations: a fall ends the episode (terminal); the time limit is a truncation that PPO
bootstraps (paper Sec. III-C; SB3 reads gymnasium's ``truncated``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pake.mdp.context import StepContext


@dataclass
class TerminationConfig:
    # Which links' ground contact is a fall is a robot fact: the spec's ``joints.fall_contact``.
    REMOVED_FIELDS: ClassVar[tuple[str, ...]] = ("fall_contact_links",)
    min_height: float = 0.18  # m
    max_tilt: float = 1.0  # rad between the base z axis and the world z axis


def fallen(ctx: StepContext, cfg: TerminationConfig) -> np.ndarray:
    """Per env: a fall contact, or the height or the tilt (angle between the base z axis and the
    world z axis) out of bounds; tilt > max ⇔ cos(tilt) < cos(max)."""
    upright = ctx.r_base_w[..., 2, 2]  # cos(tilt)
    return ctx.state.fall_contact | (ctx.height < cfg.min_height) | (upright < math.cos(cfg.max_tilt))
