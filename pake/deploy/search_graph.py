"""The latent search (pake/hlc/latent_search.py) as ONNX graphs, for an HLC that acts around it
(``env.hlc_prior="search"``): ``pake export`` writes them beside the three network graphs.

Two graphs, one per call the system env makes: ``latent_search`` is
:meth:`~pake.hlc.latent_search.LatentSearch.choose` (an episode's first search: the K fixed
draws, the glide checked from z = 0), ``latent_refine`` is
:meth:`~pake.hlc.latent_search.LatentSearch.refine` (a moved target: z = 0, the previous choice
and the fixed offsets around it, the glide checked from where z stands). Each holds the KNF
decoder, the partial chain's FK and the draws as constants, so the robot runs the search without
pake. The selection is written here in torch, step for step what ``LatentSearch._pick`` does in
NumPy (float32 decodes, float64 FK and errors, the least cost first with ties to the lower
index; the orientation slack compared in cosine space); ``pake export`` checks that both choose
the same latents (:func:`verify_search`). Where they could differ is a candidate within float64
rounding of a slack.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from pake.hlc.latent_search import LATENT_MARGIN, LatentSearch, torso_cost
from pake.kinematics.rotations import quat_to_matrix
from pake.knf.decode import Knf
from pake.knf.normalize import POSE_DIM
from pake.knf.onnx_decoder import Decoder, KnfDecoderGraph
from pake.mdp.commands import N_TORSO

SEARCH_GRAPHS = ("latent_search", "latent_refine")


def search_graphs(search: LatentSearch) -> tuple[str, ...]:
    """The graphs a search exports: with ``refine_candidates=0`` a moved target gets a full
    search again (:meth:`LatentSearch.refine`), so there is no refine graph."""
    return SEARCH_GRAPHS if search.cfg.refine_candidates else SEARCH_GRAPHS[:1]


class _Selection(nn.Module):
    """``LatentSearch._pick`` on torch tensors: per target, the least torso cost among its
    candidates that reach it within the slacks of z = 0 (candidate 0), keep the arm within
    ``max_joint_change`` of z = 0's and whose glide from ``start`` does too; none: z = 0."""

    alphas: torch.Tensor

    def __init__(self, search: LatentSearch, knf: Knf):
        super().__init__()
        cfg, spec = search.cfg, search.spec
        self.decoder, self.chain = KnfDecoderGraph(knf), search.chain
        self.pos_slack, self.ori_slack, self.max_joint_change = cfg.pos_slack, cfg.ori_slack, cfg.max_joint_change
        self.glide_checks = cfg.glide_checks
        self.spec = spec
        p = cfg.glide_points
        self.register_buffer("alphas", torch.arange(1, p + 1, dtype=torch.float32) / (p + 1))

    def _decode(self, z: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """(n, k, dim) latents against (n, 7) targets → (n, k, ref) references."""
        k, dim = z.shape[1], z.shape[2]
        rows = poses[:, None, :].expand(-1, k, -1).reshape(-1, POSE_DIM)
        refs = self.decoder(z.reshape(-1, dim), rows)
        return refs.reshape(-1, k, refs.shape[-1])

    def forward(self, poses: torch.Tensor, cands: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        k, dim = cands.shape[1], cands.shape[2]
        refs = self._decode(cands, poses)
        fk = self.chain.pose(refs.reshape(-1, refs.shape[-1]).double()).reshape(-1, k, POSE_DIM)
        target = poses.double()[:, None, :]
        pos = torch.linalg.vector_norm(fk[..., :3] - target[..., :3], dim=-1)
        # Unnormalised, as LatentSearch's _errors takes them: a float32 target's |q| is 1 within
        # 4e-8, which normalising would turn into up to 2e-4 rad of orientation error.
        rot = quat_to_matrix(target[..., 3:], normalise=False) * quat_to_matrix(fk[..., 3:], normalise=False)
        trace = rot.sum(dim=(-2, -1))
        arm0 = refs[:, :1, N_TORSO:]
        holds = (pos <= pos[:, :1] + self.pos_slack) & self._turns_within(torch.clamp((trace - 1.0) / 2.0, -1.0, 1.0))
        holds = holds & (_arm_change(refs[..., N_TORSO:], arm0) <= self.max_joint_change)
        torso = torso_cost(refs.double(), self.spec)
        cost = torch.where(holds, torso, torch.full_like(torso, float("inf")))
        m = min(self.glide_checks, k)
        best_cost, best = torch.topk(cost, m, dim=1, largest=False, sorted=True)
        chosen = torch.gather(cands, 1, best[..., None].expand(-1, -1, dim))
        ok = torch.isfinite(best_cost) & self._glide_stays(poses, chosen, start, arm0)
        first = torch.argmax(ok.to(torch.int32), dim=1, keepdim=True)  # the first that passes
        pick = torch.where(ok.any(dim=1, keepdim=True), torch.gather(best, 1, first), torch.zeros_like(first))
        return torch.gather(cands, 1, pick[..., None].expand(-1, -1, dim)).squeeze(1)

    def _turns_within(self, c: torch.Tensor) -> torch.Tensor:
        """arccos(c) ≤ arccos(c₀) + ori_slack for the (n, k) cosines ``c`` of the orientation
        errors, z = 0's first, in cosine space: ONNX Runtime has no float64 arccos, and float32's
        loses ≈ 3e-4 rad near 0. With θ₀ + slack ≥ π every candidate holds; else the bound is
        cos(θ₀ + slack) = c₀·cos(slack) − sin(θ₀)·sin(slack)."""
        if self.ori_slack >= math.pi:  # no turn exceeds π
            return torch.ones_like(c, dtype=torch.bool)
        c0 = c[:, :1]
        cos_s, sin_s = math.cos(self.ori_slack), math.sin(self.ori_slack)
        bound = c0 * cos_s - torch.sqrt(torch.clamp(1.0 - c0 * c0, min=0.0)) * sin_s
        return (c >= bound) | (c0 <= -cos_s)

    def _glide_stays(self, poses: torch.Tensor, chosen: torch.Tensor, start: torch.Tensor, arm0: torch.Tensor):
        m, dim, p = chosen.shape[1], chosen.shape[2], self.alphas.shape[0]
        if p == 0:
            return torch.ones(chosen.shape[:2], dtype=torch.bool)
        s = start[:, None, None, :]
        z = s + self.alphas[None, None, :, None] * (chosen[:, :, None, :] - s)  # (n, m, p, dim)
        refs = self._decode(z.reshape(-1, m * p, dim), poses).reshape(-1, m, p, arm0.shape[-1] + N_TORSO)
        change = _arm_change(refs[..., N_TORSO:], arm0[:, :, None])
        return change.amax(dim=-1) <= self.max_joint_change


def _arm_change(arm: torch.Tensor, arm0: torch.Tensor) -> torch.Tensor:
    return (arm - arm0).abs().amax(dim=-1)


class SearchGraph(nn.Module):
    """``latent_search``: (B, 7) EE targets in H → (B, latent) searched latents, the glide from 0."""

    candidates: torch.Tensor

    def __init__(self, search: LatentSearch, knf: Knf):
        super().__init__()
        self.select = _Selection(search, knf)
        self.register_buffer("candidates", torch.as_tensor(search.candidates))

    def forward(self, ee_target: torch.Tensor) -> torch.Tensor:
        cands = self.candidates[None].expand(ee_target.shape[0], -1, -1)
        return self.select(ee_target, cands, torch.zeros_like(cands[:, 0]))

    @staticmethod
    def io(knf: Knf) -> tuple[dict[str, int], dict[str, int]]:
        return {"ee_target": POSE_DIM}, {"latent": knf.latent_dim}


class RefineGraph(nn.Module):
    """``latent_refine``: (B, 7) targets, the (B, latent) previous choice and where z stands now
    → (B, latent): the best of z = 0, the previous choice and the offsets around it."""

    offsets: torch.Tensor

    def __init__(self, search: LatentSearch, knf: Knf):
        super().__init__()
        self.select = _Selection(search, knf)
        self.register_buffer("offsets", torch.as_tensor(search.offsets))
        self.bound = LATENT_MARGIN * search.latent_scale  # clip_latent's range

    def forward(
        self, ee_target: torch.Tensor, previous: torch.Tensor, start: torch.Tensor | None = None
    ) -> torch.Tensor:
        if start is None:  # glide_points=0: nothing reads it (io)
            start = torch.zeros_like(previous)
        near = torch.clamp(previous[:, None] + self.offsets[None], -self.bound, self.bound)
        cands = torch.cat([torch.zeros_like(previous[:, None]), previous[:, None], near], dim=1)
        return self.select(ee_target, cands, start)

    @staticmethod
    def io(knf: Knf, search: LatentSearch) -> tuple[dict[str, int], dict[str, int]]:
        """Without glide checks (``glide_points=0``) the pick does not depend on ``start``, and the
        graph has no such input."""
        inputs = {"ee_target": POSE_DIM, "previous": knf.latent_dim}
        if search.cfg.glide_points:
            inputs["start"] = knf.latent_dim
        return inputs, {"latent": knf.latent_dim}


def feeds_of(sess, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The ``feeds`` that ONNX Runtime session ``sess`` takes (a refine graph may have no ``start``)."""
    names = {i.name for i in sess.get_inputs()}
    return {k: v for k, v in feeds.items() if k in names}


def verify_search(
    search: LatentSearch, decoder: Decoder, sessions: dict, targets: np.ndarray, rng: np.random.Generator
) -> dict[str, float]:
    """Both graphs in ONNX Runtime against ``search`` (the system env's object, on ``decoder``)
    on (N, 7) ``targets``: the share of rows where they choose the same latent, and the largest
    |Δz|, beside the share of targets whose search picks other than z = 0. The refine is checked from the full search's choices, ``start`` a random share of them."""
    targets = np.asarray(targets, np.float32)
    want = search.choose(decoder, targets)
    (got,) = sessions["latent_search"].run(None, {"ee_target": targets})
    pairs = [("latent_search", want, got)]
    if "latent_refine" in sessions:
        start = (rng.uniform(size=(len(targets), 1)) * want).astype(np.float32)
        previous = want.astype(np.float32)
        want_r = search.refine(decoder, targets, previous, start)
        feeds = {"ee_target": targets, "previous": previous, "start": start}
        refine = sessions["latent_refine"]
        pairs.append(("latent_refine", want_r, refine.run(None, feeds_of(refine, feeds))[0]))
    out = {"latent_search.not_zero": float(np.mean(np.abs(want).max(axis=-1) > 0.0))}  # a check worth its name
    for name, w, g in pairs:
        diff = np.abs(np.asarray(g, np.float64) - w).max(axis=-1)
        out[f"{name}.same_choice"] = float(np.mean(diff == 0.0))
        out[f"{name}.max_abs_diff"] = float(diff.max())
    return out
