"""Which HLC stage 3 keeps: its start, z = 0 on the LLC the first HLC half-phase trains on (after
the (−)HLC run, ``--ablation``: what the (−)HLC runs), or the HLC and LLC that one of its phases
leaves, whichever does best on held-out validation episodes.

At the local budget PPO moves the HLC's mean off z = 0 before its critic can tell the latents
apart, and every such HLC so far did worse than z = 0 (docs/hlc.md#results). Validating each
candidate on Table I's protocol, on a seed that neither training nor Table I uses, makes the kept
HLC start where the (−)HLC stands and only improve. A candidate is better when more of its
episodes succeed (no fall, position < 0.1 m, orientation < 0.2 rad: Table I's success rate) or,
at an equal rate, when its mean position error is lower; a tie keeps the earlier candidate.
With ``env.hlc_prior="search"`` the start (still keyed ``START``) is the latent search instead of
z = 0: an HLC whose actions are 0 acts at the search's latent.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pake.eval.episodes import EPISODE_S, LOCKSTEP, SETTLE_S, episode_specs, run_episodes, with_timing
from pake.eval.methods import MethodInputs
from pake.hlc.env import HLCEnvConfig
from pake.robot import RobotSpec

START = "z=0"  # the candidate before any HLC training (the key of the artifact's metrics.selection)
VALIDATION_SEED = 7  # neither Table I's seed (0) nor eval-llc's (1)


@dataclasses.dataclass(frozen=True)
class ValidationEpisodes:
    """The validation episodes: Table I's protocol (fixed EE targets, 6 s, 2 s settling)."""

    seed: int
    episodes: int
    episode_s: float = EPISODE_S
    settle_s: float = SETTLE_S
    targets: str = "fixed"


def label(key: str, env: HLCEnvConfig) -> str:
    """How a log names candidate ``key``: the start is the latent search with
    ``env.hlc_prior="search"`` (keyed START all the same), otherwise z = 0."""
    if key != START:
        return f"the HLC after {key}"
    return "the latent search (the HLC's prior)" if env.hlc_prior == "search" else "z = 0"


def score(records: list[dict]) -> dict[str, float]:
    """A candidate's validation figures: success and fall rates, mean position and orientation errors."""
    return {
        "success_rate": float(np.mean([r["success"] for r in records])),
        "fall_rate": float(np.mean([r["fell"] for r in records])),
        "ee_pos": float(np.mean([r["ee_pos"] for r in records])),
        "ee_ori": float(np.mean([r["ee_ori"] for r in records])),
    }


def better(a: dict[str, float], b: dict[str, float]) -> bool:
    """Whether candidate ``a`` beats ``b``: a higher success rate, or an equal one and a lower
    mean position error."""
    if a["success_rate"] != b["success_rate"]:
        return a["success_rate"] > b["success_rate"]
    return a["ee_pos"] < b["ee_pos"]


def validate(
    episodes: ValidationEpisodes,
    spec: RobotSpec,
    env: HLCEnvConfig,
    root: Path,
    knf_path: str,
    artifacts_dir: str,
    at_zero: bool,
    workers: int,
) -> dict[str, float]:
    """Score the candidate in the run directory ``root`` (its ``llc/`` and, unless ``at_zero``,
    its ``hlc/``) on the validation episodes, as ``pake evaluate`` runs PAKE or z = 0 (with
    ``env.hlc_prior="search"``, the start is the latent search: an HLC whose actions are 0)."""
    env = with_timing(env, episodes)
    start = "Latent search" if env.hlc_prior == "search" else "(-)HLC on PAKE's LLC"
    method = start if at_zero else "PAKE"
    inputs = MethodInputs(spec, env, root, knf_path, artifacts_dir)
    return score(run_episodes(method, inputs, episode_specs(episodes, spec, env), workers, LOCKSTEP))
