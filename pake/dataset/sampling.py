"""Uniform sampling of partial references, seeded per (shard, chunk) so every shard is
independent and reproducible whatever machine, worker count or shard split produced it."""

from __future__ import annotations

import numpy as np
import torch


def chunk_seed(seed: int, shard: int, chunk: int) -> int:
    """A 63-bit seed for one chunk of one shard, derived from the dataset seed."""
    state = np.random.SeedSequence(entropy=seed, spawn_key=(shard, chunk)).generate_state(2, np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1


def sample_uniform(low: torch.Tensor, high: torch.Tensor, n: int, seed: int) -> torch.Tensor:
    """n samples uniform in the box [low, high] (per column), dtype of ``low``."""
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand((n, low.shape[0]), generator=gen, dtype=low.dtype)
    return torch.addcmul(low, u, high - low)
