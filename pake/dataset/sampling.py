"""Uniform sampling of partial references, seeded per (shard, chunk) so every shard is
independent and reproducible whatever machine, worker count or shard split produced it; and
the same with rejection (of postures whose arm passes through the body), refilled from
further seeds of the same chunk so a chunk keeps its row count."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from pake.errors import PakeError

# Refills of a chunk draw twice its missing rows (so one refill covers a rejection rate below
# 50 %) and at least 64 (so a few missing rows do not cost a refill each); a test that rejects
# nearly everything is an error after 100 refills rather than an endless loop.
REFILL_FACTOR = 2
REFILL_MIN = 64
MAX_REFILLS = 100


def chunk_seed(seed: int, shard: int, chunk: int, refill: int = 0) -> int:
    """A 63-bit seed for one chunk of one shard, derived from the dataset seed; ``refill`` > 0
    seeds the chunk's further draws that replace rejected samples (a stream of its own)."""
    key = (shard, chunk) if refill == 0 else (shard, chunk, refill)
    state = np.random.SeedSequence(entropy=seed, spawn_key=key).generate_state(2, np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1


def sample_uniform(low: torch.Tensor, high: torch.Tensor, n: int, seed: int) -> torch.Tensor:
    """n samples uniform in the box [low, high] (per column), dtype of ``low``."""
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand((n, low.shape[0]), generator=gen, dtype=low.dtype)
    return torch.addcmul(low, u, high - low)


def sample_accepted(
    low: torch.Tensor,
    high: torch.Tensor,
    n: int,
    seed: int,
    shard: int,
    chunk: int,
    reject: Callable[[torch.Tensor], torch.Tensor],
) -> tuple[torch.Tensor, int, int]:
    """The chunk's n uniform samples with those that ``reject`` flags ((n,) bool) replaced by
    the chunk's refill draws, in draw order: still a pure function of (seed, shard, chunk).
    Returns (samples, draws checked, draws rejected)."""
    q = sample_uniform(low, high, n, chunk_seed(seed, shard, chunk))
    bad = reject(q)
    checked, rejected = n, int(bad.sum())
    parts, have = [q[~bad]], n - rejected
    refill = 0
    while have < n:
        refill += 1
        if refill > MAX_REFILLS:
            raise PakeError(
                f"rejection sampling: shard {shard} chunk {chunk} still lacks {n - have} of {n} rows after "
                f"{MAX_REFILLS} refills ({rejected} of {checked} draws rejected): the test rejects nearly everything"
            )
        m = max(REFILL_MIN, REFILL_FACTOR * (n - have))
        extra = sample_uniform(low, high, m, chunk_seed(seed, shard, chunk, refill))
        bad = reject(extra)
        checked, rejected = checked + m, rejected + int(bad.sum())
        parts.append(extra[~bad][: n - have])
        have += len(parts[-1])
    return (q if len(parts) == 1 else torch.cat(parts)), checked, rejected
