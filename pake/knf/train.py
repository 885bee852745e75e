"""Pieces of the KNF training loop: the shard stream, SoftFlow, the NaN guard, the LR schedule,
checkpoints and validation. :class:`pake.knf.trainer.KnfTrainer` wires them together.

Every random choice (data order, padding, SoftFlow noise) is a pure function of (seed, step),
so a run resumed from a checkpoint continues exactly as an uninterrupted one would, and a run
with fewer ``steps`` is a prefix of a longer one with the same config.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pake.dataset.sampling import chunk_seed
from pake.dataset.store import Dataset
from pake.errors import PakeError
from pake.knf.decode import Knf, Latent, draw_latent
from pake.knf.flow import KnfFlow
from pake.knf.metrics import pose_errors
from pake.knf.normalize import Normalizer
from pake.safe_io import flatten_optimizer, load_bundle, save_bundle, unflatten_optimizer

_EPOCH_STREAM = 1 << 20  # spawn-key offsets: data order and per-step noise draw disjoint seeds
_NOISE_STREAM = 2 << 20


@dataclass
class Batch:
    x: torch.Tensor  # (B, 9) normalised partial references
    c: torch.Tensor  # (B, 9) normalised condition (no SoftFlow column yet)


class ShardStream:
    """Training batches read shard by shard from a dataset artifact's zarr store.

    Only one shard (1 M rows in the local profile) is in memory at a time. The last
    ``holdout_rows`` rows of the dataset are never trained on: they are the validation set.
    Epoch e visits the shards in a seeded random order and each shard's rows in a seeded
    permutation; a shard's last partial batch is dropped (a different remainder every epoch).
    """

    def __init__(self, data: Dataset, normalizer: Normalizer, batch: int, seed: int, holdout_rows: int):
        self.data, self.norm, self.batch, self.seed = data, normalizer, batch, seed
        self.n_train = len(data) - holdout_rows
        if self.n_train < batch:
            raise PakeError(
                f"dataset {data.path.name}: {len(data)} pairs leave {self.n_train} for training after "
                f"{holdout_rows} held out, fewer than one batch of {batch}"
            )
        size = data.shard_size
        self.shards = [(s, min(size, self.n_train - s * size)) for s in range(-(-self.n_train // size))]
        self.per_shard = [rows // batch for _, rows in self.shards]
        self.per_epoch = sum(self.per_shard)
        if self.per_epoch == 0:
            raise PakeError(f"batch={batch}: larger than every dataset shard ({size} rows)")

    def _load(self, shard: int, rows: int, epoch: int) -> tuple[torch.Tensor, torch.Tensor]:
        q_np, pose_np = self.data.shard(shard)
        q = torch.from_numpy(np.ascontiguousarray(q_np[:rows]))
        pose = torch.from_numpy(np.ascontiguousarray(pose_np[:rows]))
        gen = torch.Generator().manual_seed(chunk_seed(self.seed, _EPOCH_STREAM + epoch, shard))
        perm = torch.randperm(rows, generator=gen)
        return self.norm.x_from_q(q)[perm], self.norm.condition(pose)[perm]

    def batches(self, start_step: int = 0) -> Iterator[Batch]:
        """Batches for steps start_step, start_step + 1, … (endless)."""
        epoch, offset = divmod(start_step, self.per_epoch)
        while True:
            gen = torch.Generator().manual_seed(chunk_seed(self.seed, _EPOCH_STREAM + epoch, 1 << 30))
            order = torch.randperm(len(self.shards), generator=gen).tolist()
            for k in order:
                n = self.per_shard[k]
                if offset >= n:
                    offset -= n
                    continue
                shard, rows = self.shards[k]
                x, c = self._load(shard, rows, epoch)
                for b in range(offset, n):
                    sl = slice(b * self.batch, (b + 1) * self.batch)
                    yield Batch(x[sl], c[sl])
                offset = 0
            epoch += 1


def holdout(data: Dataset, rows: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The held-out tail of the dataset (q, pose): validation data the stream never yields."""
    n = len(data)
    return torch.from_numpy(data.q[n - rows : n]), torch.from_numpy(data.pose[n - rows : n])


def step_generator(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(chunk_seed(seed, _NOISE_STREAM, step))


def softflow_inputs(
    batch: Batch, width: int, sigma: float, pad_noise: float, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad x to the flow width with pad_noise·N(0, 1), add SoftFlow noise N(0, I)·v·sigma with
    v ~ U(0, 1) per sample, and append v to the condition (Kim et al. 2020; docs/knf.md#softflow)."""
    b, d = batch.x.shape
    pad = pad_noise * torch.randn((b, width - d), generator=gen)
    x = torch.cat((batch.x, pad), dim=-1)
    level = torch.rand((b, 1), generator=gen)
    x = x + torch.randn(x.shape, generator=gen) * (level * sigma)
    return x, torch.cat((batch.c, level), dim=-1)


def lr_at(step: int, lr: float, gamma: float, every: int) -> float:
    """Step decay by optimisation step, not epoch (docs/knf.md#learning-rate-and-schedule)."""
    return lr * gamma ** (step // every)


class NanGuard:
    """Skips steps whose loss or gradient is not finite, counts them, and aborts after ``limit``."""

    def __init__(self, limit: int, skipped: int = 0):
        self.limit, self.skipped = limit, skipped

    def ok(self, loss: torch.Tensor, grad_norm: torch.Tensor, step: int) -> bool:
        if bool(torch.isfinite(loss)) and bool(torch.isfinite(grad_norm)):
            return True
        self.skipped += 1
        if self.skipped > self.limit:
            raise PakeError(
                f"train-knf: {self.skipped} non-finite losses or gradients by step {step} "
                f"(max_nan_skips={self.limit}); the last checkpoint is kept — lower lr or grad_clip "
                "(--set lr=...) and rerun to resume"
            )
        return False


def train_step(
    flow: KnfFlow, opt: torch.optim.Optimizer, x: torch.Tensor, c: torch.Tensor, grad_clip: float, bf16: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward and backward of one NLL step with gradient-norm clipping; returns (loss, grad norm).

    No optimiser step: :func:`guarded_step` decides whether to take it.
    """
    opt.zero_grad(set_to_none=True)
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
        loss = flow.nll(x, c).mean()
    if not torch.isfinite(loss):
        return loss.detach(), torch.tensor(float("nan"), device=x.device)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(flow.parameters(), grad_clip)
    return loss.detach(), grad_norm


def guarded_step(
    flow: KnfFlow,
    opt: torch.optim.Optimizer,
    guard: NanGuard,
    x: torch.Tensor,
    c: torch.Tensor,
    grad_clip: float,
    bf16: bool,
    step: int,
) -> tuple[float | None, float]:
    """:func:`train_step`, then the optimiser step only if the guard passes: (loss or None, grad norm)."""
    loss, grad_norm = train_step(flow, opt, x, c, grad_clip, bf16)
    if guard.ok(loss, grad_norm, step):
        opt.step()
        return float(loss), float(grad_norm)
    opt.zero_grad(set_to_none=True)
    return None, float(grad_norm)


FLOW, OPT = "flow.", "optimizer."


def save_checkpoint(path: Path, state: dict) -> None:
    """Weights, optimiser moments and counters in one safetensors file (:mod:`pake.safe_io`),
    written atomically: a crash mid-save leaves the previous checkpoint intact."""
    rest = {k: v for k, v in state.items() if k not in ("state_dict", "optimizer")}
    tensors = {f"{FLOW}{k}": v for k, v in state["state_dict"].items()}
    if "optimizer" in state:
        opt_tensors, opt_meta = flatten_optimizer(state["optimizer"], OPT)
        tensors.update(opt_tensors)
        rest["optimizer"] = opt_meta
    save_bundle(path, tensors, rest)


def load_checkpoint(path: Path) -> dict:
    """A checkpoint of :func:`save_checkpoint` (or a KNF model file: weights, no optimiser)."""
    tensors, meta = load_bundle(path, f"checkpoint {path}")
    if any(k.startswith(FLOW) for k in tensors):
        state = {**meta, "state_dict": {k[len(FLOW) :]: v for k, v in tensors.items() if k.startswith(FLOW)}}
        if "optimizer" in meta:
            state["optimizer"] = unflatten_optimizer(tensors, meta["optimizer"], OPT)
        return state
    return {**meta, "state_dict": tensors}  # a model file: its tensors are the flow's weights


@torch.no_grad()
def validate(
    knf: Knf, q_val: torch.Tensor, pose_val: torch.Tensor, n_poses: int, n_samples: int, seed: int
) -> dict[str, float]:
    """Held-out NLL (SoftFlow level 0) and FK errors of decoded references on held-out poses,
    at z = 0 and at the paper's latent 0.7·tanh(N(0, I)); medians in mm and degrees."""
    gen = torch.Generator().manual_seed(chunk_seed(seed, _NOISE_STREAM - 1, 0))
    nll = []
    for start in range(0, len(q_val), 4096):
        q, pose = q_val[start : start + 4096], pose_val[start : start + 4096]
        x = knf.norm.x_from_q(q)
        x = torch.cat((x, torch.zeros((len(x), knf.latent_dim - x.shape[1]))), dim=-1)
        nll.append(knf.flow.nll(x, knf.condition(pose)))
    out = {"nll": float(torch.cat(nll).mean())}
    poses = pose_val[:n_poses]
    modes: tuple[tuple[str, Latent, int], ...] = (("z0", "zero", 1), ("tanh", "tanh", n_samples))
    for name, mode, n in modes:
        rep = poses.repeat_interleave(n, dim=0)
        q = knf.decode(draw_latent(mode, (len(rep), knf.latent_dim), None, gen), rep)
        pos, rot = pose_errors(knf.chain, q, rep)
        out[f"pos_mm_median_{name}"] = float(pos.median()) * 1e3
        out[f"rot_deg_median_{name}"] = float(rot.median()) * 57.29577951308232
    return out
