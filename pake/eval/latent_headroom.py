"""What a choice of latent could gain on one LLC: the system run at K constant latents, and per
episode the run that did best kept (an oracle's pick, not a policy).

An HLC can only improve on z = 0 where some latent beats it on a target. Picking the best of K
runs per episode also gains from chance alone: each run perturbs the episode's trajectory, and
the least of K noisy errors is smaller than one. The same pick among K latents of a tiny std
(the control, which changes the references by nothing that matters) measures that part; the
difference between the two picks is what choosing the latent per target is worth
(``pake latent-headroom``, docs/hlc.md#stage-3-on-leg-6).
"""

from __future__ import annotations

import numpy as np

from pake.hlc.latent_search import draw_latents
from pake.hlc.selection import score

# The latents draw from the seed under spawn key (2, group): a namespace of its own, apart from the
# episodes' seed, (seed, i) and (seed, i, 1) streams (pake/eval/episodes.py) and the latent
# search's spawn key (3,), whatever the episode count.
LATENT_STREAM = 2


def draw_group(seed: int, group: int, count: int, std: float, dim: int, latent_scale: float) -> np.ndarray:
    """``count`` constant latents of group ``group``, N(0, std²) per coordinate, clipped into the
    HLC's range: a pure function of (seed, group), so each group's draws are its own."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LATENT_STREAM, group)))
    return draw_latents(rng, count, std, dim, latent_scale)


def best_of(runs: list[list[dict]]) -> dict[str, float]:
    """Per episode, the run that did best (no fall before a fall, then the least position
    error), scored as one candidate is (:func:`pake.hlc.selection.score`: every episode counted)."""
    if not runs or any(len(r) != len(runs[0]) for r in runs):
        raise ValueError("best_of: expected one or more runs over the same episodes")
    picked = []
    for episode in zip(*runs):
        if len({r["episode"] for r in episode}) != 1:
            raise ValueError("best_of: the runs' records are not of the same episodes, in the same order")
        picked.append(min(episode, key=lambda r: (r["fell"], r["ee_pos"])))
    return score(picked)
