"""A latent chosen by search, not by a learned HLC (not the paper's): for each EE target, the
latent among K fixed draws whose decoded partial reference keeps the torso nearest its nominal
pose while its FK still reaches the target as well as z = 0's does and its arm stays on z = 0's
IK branch.

Why: on a fixed LLC the EE error grows with how far the reference's torso is from nominal (on
stage 3's validation episodes at z = 0, the position error correlates +0.44 with |roll|, +0.30
with |pitch| and +0.35 with |h − h_nominal|: docs/hlc.md#latent-search). The KNF's latent spans
the torso's redundancy at a fixed EE pose, so a latent can bring the torso back toward nominal
without moving the EE target. A first search is a pure function of the target, and z glides to
the searched latent from 0 (:func:`follow`): a fixed target is searched once per episode. A moving
target is searched again near the previous choice (:meth:`LatentSearch.refine`), so along a
trajectory the choice also depends on where it came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pake import ranges
from pake.config import check_seed
from pake.eval.metrics import orientation_error, position_error
from pake.kinematics import PartialChain
from pake.knf.onnx_decoder import Decoder
from pake.mdp.commands import N_TORSO
from pake.mdp.frames import quat_wxyz_to_matrix
from pake.robot import RobotSpec

LATENT_MARGIN = 0.95  # draws stay within ±0.95·λ, inside the range z = λ·tanh(a) reaches (Eq. 1)
# The candidates draw from the seed under this spawn key: a namespace of its own, apart from the
# episodes' (seed, i) and (seed, i, 1) streams (pake/eval/episodes.py), whatever the episode count.
SEARCH_STREAM = 3


def draw_latents(rng: np.random.Generator, count: int, std: float, dim: int, latent_scale: float) -> np.ndarray:
    """``count`` latents, N(0, std²) per coordinate, clipped into the HLC's range (Eq. 1)."""
    return clip_latent(rng.normal(0.0, std, (count, dim)), latent_scale)


def clip_latent(z: np.ndarray, latent_scale: float) -> np.ndarray:
    """Latents clipped into ±LATENT_MARGIN·λ, where every draw and refinement of the search stays."""
    bound = LATENT_MARGIN * latent_scale
    return np.clip(z, -bound, bound)


@dataclass
class LatentSearchConfig:
    candidates: int = 512  # K latents tried per target, z = 0 among them
    std: float = 0.35  # of each coordinate's N(0, std²) draw, about half of λ = 0.7 (Eq. 1)
    seed: int = 0
    # A candidate may reach the target this much worse than z = 0 does (FK of its reference):
    pos_slack: float = 0.003  # m
    ori_slack: float = 0.02  # rad
    # z follows the searched latent through a first-order low-pass of this time constant (0: at
    # once): the reference then moves smoothly from z = 0's as an episode starts, and a target
    # that moves (training's Bézier curves) never makes it jump between candidates. 0.2 s is 10
    # HLC steps: settled well inside Table I's 2 s before scoring.
    time_constant: float = 0.2  # s
    # A moving target is searched again once it has moved this far from where it was last
    # searched (a search costs K decodes; in between, z holds and the KNF still decodes the
    # current target). A fixed target is searched once. At 2 cm / 0.05 rad the search-tuned
    # (−)HLC run trains at ≈ 300 steps/s, against 59 when searching every HLC step (docs/hlc.md).
    research_distance: float = 0.02  # m
    research_angle: float = 0.05  # rad
    # A candidate's arm joints may each differ from z = 0's reference by at most this: the arm
    # stays on z = 0's IK branch. Unbounded, the search chose for some targets an arm a joint of
    # which was 2.9–3.7 rad from z = 0's, and the glide swung the arm round: 5 of its 7 extra
    # falls on Table I's episodes (docs/hlc.md#latent-search).
    max_joint_change: float = 0.6  # rad
    # The glide decodes every z between where z stands (0 at an episode's start) and the chosen
    # latent, and the decoder may change branch on the way. The ``glide_checks`` least-cost
    # candidates are decoded at ``glide_points`` evenly spaced points of their glide; the first
    # whose arm stays within max_joint_change of z = 0's at each is chosen (if none does, z = 0).
    glide_checks: int = 8
    glide_points: int = 3
    # A moving target searched again is searched near its previous choice (:meth:`LatentSearch.refine`):
    # among that choice, z = 0 and ``refine_candidates`` fixed offsets of std ``refine_std``
    # added to it, its glide checked from where z stands. The choice then follows the target
    # instead of jumping across the latent space, and a re-search costs ≈ 1/5 of a full one
    # (docs/hlc.md#latent-search). 0: every search is a full one, over the K draws.
    refine_candidates: int = 64
    refine_std: float = 0.1

    def validate(self, key: str) -> None:
        check_seed(self.seed, f"{key}.seed={self.seed}")
        ranges.at_least(f"{key}.candidates", self.candidates, 1)
        ranges.positive(f"{key}.std", self.std)
        ranges.non_negative(f"{key}.pos_slack", self.pos_slack)
        ranges.non_negative(f"{key}.ori_slack", self.ori_slack)
        ranges.non_negative(f"{key}.time_constant", self.time_constant)
        ranges.non_negative(f"{key}.research_distance", self.research_distance)
        ranges.non_negative(f"{key}.research_angle", self.research_angle)
        ranges.positive(f"{key}.max_joint_change", self.max_joint_change)
        ranges.at_least(f"{key}.glide_checks", self.glide_checks, 1)
        ranges.non_negative(f"{key}.glide_points", self.glide_points)
        ranges.non_negative(f"{key}.refine_candidates", self.refine_candidates)
        ranges.positive(f"{key}.refine_std", self.refine_std)


def torso_cost(refs, spec: RobotSpec):
    """Σ ((x − x_nominal) / half-range)² over the reference's torso (h, roll, pitch), of a NumPy array
    or a float64 torch tensor (the exported search, pake/deploy/search_graph.py): nominal is the
    spec's base height and level; half-ranges are the partial reference's (robot_description/)."""
    nominal: np.ndarray | torch.Tensor = np.array([spec.nominal_base_height, 0.0, 0.0])
    half: np.ndarray | torch.Tensor = (spec.ref_high[:N_TORSO] - spec.ref_low[:N_TORSO]) / 2.0
    if isinstance(refs, torch.Tensor):
        nominal, half = torch.as_tensor(nominal, dtype=refs.dtype), torch.as_tensor(half, dtype=refs.dtype)
    return (((refs[..., :N_TORSO] - nominal) / half) ** 2).sum(-1)


def follow(z: np.ndarray, target: np.ndarray, dt: float, time_constant: float) -> np.ndarray:
    """One step of z's low-pass toward ``target`` (forward Euler, gain dt/τ): z moves without
    jumps. The KNF decodes the same EE target at every z on the way; only the searched latent
    itself was checked to reach it within the slacks."""
    return z + follow_gain(dt, time_constant) * (target - z)


def follow_gain(dt: float, time_constant: float) -> float:
    """The low-pass's gain per step of ``dt``: dt/τ, at most 1 (τ = 0: at once)."""
    return 1.0 if time_constant <= dt else dt / time_constant


def _errors(poses: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and orientation errors between (…, 7) poses (x, y, z, qw, qx, qy, qz), in float64."""
    poses, targets = np.asarray(poses, np.float64), np.asarray(targets, np.float64)
    pos = position_error(poses[..., :3], targets[..., :3])
    return pos, orientation_error(quat_wxyz_to_matrix(poses[..., 3:]), quat_wxyz_to_matrix(targets[..., 3:]))


def moved(last: np.ndarray, now: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """Which of the (n, 7) poses ``now`` moved more than ``distance`` or turned more than
    ``angle`` from ``last`` (NaN rows: never searched, always moved)."""
    dist, turn = _errors(now, last)
    return ~(dist <= distance) | ~(turn <= angle)  # NaN compares False: moved


class LatentSearch:
    """Chooses z per EE target pose. The candidates are drawn once, so the choice for a target is
    the same in every env and every episode."""

    def __init__(self, spec: RobotSpec, cfg: LatentSearchConfig, latent_dim: int, latent_scale: float):
        self.spec, self.cfg = spec, cfg
        self.chain = PartialChain.from_spec(spec)
        self.latent_scale = latent_scale
        rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(SEARCH_STREAM,)))
        cand = draw_latents(rng, cfg.candidates, cfg.std, latent_dim, latent_scale)
        cand[0] = 0.0  # z = 0, the (−)HLC's latent: the fallback wherever nothing beats it
        self.candidates = cand.astype(np.float32)
        self.offsets = rng.normal(0.0, cfg.refine_std, (cfg.refine_candidates, latent_dim)).astype(np.float32)

    def choose(self, decoder: Decoder, poses: np.ndarray, clear: bool = False) -> np.ndarray:
        """(n, 7) EE target poses (x, y, z, qw, qx, qy, qz in H) → (n, latent_dim) latents, each
        the best of the K draws, its glide checked from z = 0."""
        n = len(poses)
        cands = np.broadcast_to(self.candidates, (n, *self.candidates.shape))
        return self._pick(decoder, poses, cands, np.zeros((n, cands.shape[-1]), np.float32), clear)

    def refine(
        self, decoder: Decoder, poses: np.ndarray, previous: np.ndarray, start: np.ndarray, clear: bool = False
    ) -> np.ndarray:
        """The search again for targets that moved: each pose's best among z = 0, its
        ``previous`` choice and the fixed offsets around it, its glide checked from ``start``
        (where z stands now). No offsets configured: a full search (:meth:`choose`)."""
        if self.cfg.refine_candidates == 0:
            return self.choose(decoder, poses, clear)
        previous = np.asarray(previous, np.float32)
        near = clip_latent(previous[:, None] + self.offsets, self.latent_scale)
        cands = np.concatenate([np.zeros_like(previous[:, None]), previous[:, None], near], axis=1)
        return self._pick(decoder, poses, cands, np.asarray(start, np.float32), clear)

    def _pick(
        self, decoder: Decoder, poses: np.ndarray, cands: np.ndarray, start: np.ndarray, clear: bool
    ) -> np.ndarray:
        """Per pose, the least torso cost among its (n, k, dim) candidates (z = 0 first) that
        reach the target within the slacks of z = 0, keep the arm on z = 0's branch and whose
        glide from ``start`` keeps it there too (none: z = 0)."""
        poses = np.asarray(poses, np.float32)
        n, k, dim = cands.shape
        refs = decoder(cands.reshape(n * k, dim), np.repeat(poses, k, axis=0), clear).reshape(n, k, -1)
        with torch.no_grad():
            fk = self.chain.pose(torch.as_tensor(refs.reshape(n * k, -1), dtype=torch.float64)).numpy()
        pos, ori = _errors(fk.reshape(n, k, -1), np.repeat(poses[:, None], k, axis=1))
        holds = (pos <= pos[:, :1] + self.cfg.pos_slack) & (ori <= ori[:, :1] + self.cfg.ori_slack)
        arm0 = refs[:, :1, N_TORSO:]  # z = 0's arm, (n, 1, joints)
        holds &= _arm_change(refs[..., N_TORSO:], arm0) <= self.cfg.max_joint_change
        cost = np.where(holds, torso_cost(refs, self.spec), np.inf)  # z = 0 always holds
        best = np.argsort(cost, axis=1, kind="stable")[:, : self.cfg.glide_checks]  # least cost first
        chosen = np.take_along_axis(cands, best[..., None], axis=1)  # (n, m, dim)
        ok = np.isfinite(np.take_along_axis(cost, best, axis=1)) & self._glide_stays(
            decoder, poses, chosen, start, arm0, clear
        )
        pick = np.where(ok.any(axis=1), best[np.arange(n), ok.argmax(axis=1)], 0)
        return cands[np.arange(n), pick].astype(np.float64)

    def _glide_stays(
        self, decoder: Decoder, poses: np.ndarray, chosen: np.ndarray, start: np.ndarray, arm0: np.ndarray, clear: bool
    ) -> np.ndarray:
        """(n, m): whether the glide from ``start`` to each of the (n, m, dim) candidates keeps the
        decoded arm within max_joint_change of z = 0's at every checked point."""
        n, m, dim = chosen.shape
        p = self.cfg.glide_points
        if p == 0:
            return np.ones((n, m), bool)
        alphas = (np.arange(1, p + 1, dtype=np.float32) / (p + 1))[None, None, :, None]
        s = start[:, None, None, :]
        z = s + alphas * (chosen[:, :, None, :] - s)  # (n, m, p, dim)
        refs = decoder(z.reshape(n * m * p, dim), np.repeat(poses, m * p, axis=0), clear).reshape(n, m, p, -1)
        return np.max(_arm_change(refs[..., N_TORSO:], arm0[:, :, None]), axis=-1) <= self.cfg.max_joint_change


def _arm_change(arm: np.ndarray, arm0: np.ndarray) -> np.ndarray:
    """The largest joint difference [rad] between arm references and z = 0's (broadcast)."""
    return np.max(np.abs(arm - arm0), axis=-1)
