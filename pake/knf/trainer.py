"""The KNF training loop as an object: build it from a config (train-knf's ``KnfConfig``,
stages/train_knf.py), a dataset and a device, ``fit``, save its ``state_dict`` and continue it
later with ``load_state_dict``.

The loop is the pieces of :mod:`pake.knf.train` in a fixed order. Every random draw after the
initial weights is a function of (seed, step) (:func:`~pake.knf.train.step_generator`, the
shard stream's order), and the checkpoint holds the weights, the AdamW moments and the
counters, so a run interrupted at step k and continued from its checkpoint ends with the same
weights as one that ran straight through. Where the loop reports to (the log file, TensorBoard,
a progress bar) is the caller's, through :class:`TrainerHooks`; ``stages/train_knf.py`` is one
such caller.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from pake.config import to_dict
from pake.dataset.store import Dataset
from pake.errors import PakeError
from pake.knf.decode import Knf
from pake.knf.flow import KnfFlow
from pake.knf.normalize import COND_DIM, Normalizer
from pake.knf.train import (
    Batch,
    NanGuard,
    ShardStream,
    guarded_step,
    holdout,
    lr_at,
    save_checkpoint,
    softflow_inputs,
    step_generator,
    validate,
)
from pake.robot import RobotSpec

if TYPE_CHECKING:  # a stage keeps its config class in its own module (stages/kinds.py)
    from stages.train_knf import KnfConfig


def build_flow(cfg: KnfConfig, ref_dim: int) -> KnfFlow:
    """A freshly initialised flow: seeds torch's global generator first, so that the initial
    weights are a function of ``cfg.seed`` alone."""
    if cfg.flow.width < ref_dim:
        raise PakeError(f"flow.width={cfg.flow.width}: must be at least the reference dimension {ref_dim}")
    torch.manual_seed(cfg.seed)
    f = cfg.flow
    return KnfFlow(f.width, COND_DIM + 1, f.n_layers, f.hidden, f.n_hidden, f.clamp, perm_seed=cfg.seed)


class TrainerHooks:
    """Where :meth:`KnfTrainer.fit` reports; each is a no-op here, a caller overrides what it shows."""

    def log(self, message: str) -> None:
        """A line for the run's log (a skipped step, a validation)."""

    def scalar(self, tag: str, value: float, step: int) -> None:
        """A TensorBoard-style scalar (``train/nll``, ``val/nll``, ...)."""

    def progress(self, step: int, nll: float, samples_per_s: float, val: dict[str, float]) -> None:
        """Every ``log_every`` steps: the mean NLL since the last call, the throughput and the
        latest validation metrics (empty before the first validation)."""


class _Window:
    """Training NLL and throughput since the last log step."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.losses: list[float] = []
        self.t0, self.n = time.perf_counter(), 0

    def nll(self) -> float:
        return sum(self.losses) / max(len(self.losses), 1)

    def samples_per_s(self, batch: int) -> float:
        return self.n * batch / max(time.perf_counter() - self.t0, 1e-9)


class KnfTrainer:
    """Maximum-likelihood training of the KNF with SoftFlow noise, AdamW, step decay,
    gradient-norm clipping and a NaN guard (paper Sec. III-B.2; docs/knf.md#following-ikflow).

    The flow trains on ``device``; validation and :meth:`knf` run on the CPU, as the HLC does
    (on a copy of the flow when it trains elsewhere). ``step``, ``train_s`` and ``guard.skipped``
    are the counters a checkpoint carries.
    """

    def __init__(
        self,
        cfg: KnfConfig,
        data: Dataset,
        normalizer: Normalizer,
        spec: RobotSpec,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg, self.spec, self.normalizer = cfg, spec, normalizer
        self.device = torch.device(device)
        self.config_dict = to_dict(cfg)  # what a checkpoint records, to refuse resuming another config
        self.flow = build_flow(cfg, spec.ref_dim).to(self.device)
        self.opt = torch.optim.AdamW(self.flow.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.stream = ShardStream(data, normalizer, cfg.batch, cfg.seed, cfg.holdout_rows)
        self.q_val, self.pose_val = holdout(data, cfg.holdout_rows)
        self.guard = NanGuard(cfg.max_nan_skips)
        self.step, self.train_s = 0, 0.0
        self._grad_norm = math.nan  # of the latest step, for the log

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.flow.parameters())

    # ---- state ------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The checkpoint (:func:`~pake.knf.train.save_checkpoint` writes it): weights, optimiser
        state, counters and the config."""
        return {
            "state_dict": self.flow.state_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "train_s": self.train_s,
            "nan_skipped": self.guard.skipped,
            "config": self.config_dict,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint, or from a model file (weights and step, no optimiser state:
        the AdamW moments then restart from zero)."""
        self.flow.load_state_dict(state["state_dict"])
        if "optimizer" in state:
            self.opt.load_state_dict(state["optimizer"])
        self.step, self.train_s = int(state.get("step", 0)), float(state.get("train_s", 0.0))
        self.guard.skipped = int(state.get("nan_skipped", 0))

    def save(self, path: Path) -> None:
        save_checkpoint(path, self.state_dict())

    def knf(self) -> Knf:
        """The model as the HLC gets it: on the CPU (a copy when training elsewhere)."""
        flow = self.flow if self.device.type == "cpu" else copy.deepcopy(self.flow).cpu()
        return Knf(flow, self.normalizer, self.spec)

    # ---- training ---------------------------------------------------------------------------
    def validation_metrics(self) -> dict[str, float]:
        """Validation metrics on the held-out rows (:func:`~pake.knf.train.validate`)."""
        cfg = self.cfg
        return validate(self.knf(), self.q_val, self.pose_val, cfg.val_poses, cfg.val_samples, cfg.seed)

    def train_step(self, batch: Batch) -> tuple[float | None, float]:
        """One optimisation step at ``self.step`` on ``batch`` (the step's noise and learning rate
        are those of the step number); (loss or None when skipped, gradient norm)."""
        cfg = self.cfg
        x, c = softflow_inputs(
            batch, cfg.flow.width, cfg.softflow_sigma, cfg.pad_noise, step_generator(cfg.seed, self.step)
        )
        x, c = x.to(self.device, non_blocking=True), c.to(self.device, non_blocking=True)
        for group in self.opt.param_groups:
            group["lr"] = lr_at(self.step, cfg.lr, cfg.lr_gamma, cfg.lr_step)
        return guarded_step(self.flow, self.opt, self.guard, x, c, cfg.grad_clip, cfg.bf16, self.step)

    def fit(
        self, steps: int | None = None, hooks: TrainerHooks | None = None, checkpoint: Path | None = None
    ) -> dict[str, float]:
        """Train from ``self.step`` up to ``steps`` (default: the config's); returns the last
        validation metrics. Logging, validation and checkpoints (to ``checkpoint``) fall every
        ``log_every`` / ``val_every`` / ``ckpt_every`` steps and at the config's last step, so a
        shorter ``fit`` followed by another one does what a single one would. A fit with nothing
        left to train validates the weights it has."""
        hooks = hooks or TrainerHooks()
        end = self.cfg.steps if steps is None else steps
        val: dict[str, float] = {}
        window = _Window()
        batches = self.stream.batches(self.step)
        while self.step < end:
            self._advance(batches, window, hooks)
            val = self._periodic(window, val, hooks, checkpoint)
        return val or self._validate(hooks)

    def _advance(self, batches: Iterator[Batch], window: _Window, hooks: TrainerHooks) -> None:
        t0 = time.perf_counter()
        loss, self._grad_norm = self.train_step(next(batches))
        if loss is not None:
            window.losses.append(loss)
        else:
            hooks.log(f"step {self.step}: non-finite loss/gradient skipped ({self.guard.skipped} so far)")
        self.step += 1
        self.train_s += time.perf_counter() - t0
        window.n += 1

    def _due(self, every: int) -> bool:
        return self.step % every == 0 or self.step == self.cfg.steps

    def _periodic(
        self, window: _Window, val: dict[str, float], hooks: TrainerHooks, checkpoint: Path | None
    ) -> dict[str, float]:
        """What falls due after a step: log, validation, checkpoint; the latest validation metrics."""
        cfg = self.cfg
        if self._due(cfg.log_every):
            nll, rate = window.nll(), window.samples_per_s(cfg.batch)
            for tag, value in (("nll", nll), ("lr", self.opt.param_groups[0]["lr"]), ("grad_norm", self._grad_norm),
                               ("nan_skipped", self.guard.skipped), ("samples_per_s", rate)):  # fmt: skip
                hooks.scalar(f"train/{tag}", value, self.step)
            hooks.progress(self.step, nll, rate, val)
            window.reset()
        if self._due(cfg.val_every):
            val = self._validate(hooks)
        if checkpoint is not None and self._due(cfg.ckpt_every):
            self.save(checkpoint)
        return val

    def _validate(self, hooks: TrainerHooks) -> dict[str, float]:
        val = self.validation_metrics()
        for k, v in val.items():
            hooks.scalar(f"val/{k}", v, self.step)
        hooks.log(f"step {self.step}: validation " + ", ".join(f"{k} {v:.4g}" for k, v in val.items()))
        return val
