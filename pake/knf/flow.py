"""The KNF's invertible network (paper Sec. III-B.2): GLOW affine couplings with fixed permutations.

Plain torch, following IKFlow's design (docs/knf.md#coupling-architecture): ``n_layers`` × [fixed random
permutation → two-sided affine coupling], the condition concatenated to every coefficient net's
input, log-scales soft-clamped as ``clamp · 0.636 · atan(s)``, a standard-normal base. There is
no ActNorm or 1×1 layer, as in IKFlow. "Forward" maps data x to latent z (training, NLL);
:meth:`KnfFlow.inverse` maps z to x (decoding).
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

ATAN_GAIN = 0.636  # ≈ 2/π: |s| < clamp (FrEIA's ATAN soft clamp, which IKFlow uses)


def coefficient_net(n_in: int, n_out: int, hidden: int, n_hidden: int) -> nn.Sequential:
    """Fully connected net: n_hidden layers of width ``hidden``, LeakyReLU (paper: 3 × 1024).

    The last layer starts at zero, so every coupling starts as the identity (Glow Sec. 3.3:
    "helps training very deep networks"); IKFlow keeps PyTorch's default there instead.
    """
    layers: list[nn.Module] = []
    width = n_in
    for _ in range(n_hidden):
        layers += [nn.Linear(width, hidden), nn.LeakyReLU()]
        width = hidden
    last = nn.Linear(width, n_out)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    layers.append(last)
    return nn.Sequential(*layers)


class GlowCoupling(nn.Module):
    """Two-sided affine coupling: x2 is scaled/shifted from (x1, c), then x1 from (y2, c)."""

    def __init__(self, dim: int, cond_dim: int, hidden: int, n_hidden: int, clamp: float):
        super().__init__()
        self.d1 = dim // 2  # IKFlow's split: for odd widths the first half is the smaller one
        self.d2 = dim - self.d1
        self.clamp = clamp
        self.net1 = coefficient_net(self.d1 + cond_dim, 2 * self.d2, hidden, n_hidden)
        self.net2 = coefficient_net(self.d2 + cond_dim, 2 * self.d1, hidden, n_hidden)

    def _st(self, net: nn.Module, u: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s, t = net(torch.cat((u, c), dim=-1)).to(u.dtype).chunk(2, dim=-1)  # bf16 autocast → x dtype
        return self.clamp * ATAN_GAIN * torch.atan(s), t

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x1, x2 = x[:, : self.d1], x[:, self.d1 :]
        s2, t2 = self._st(self.net1, x1, c)
        y2 = x2 * torch.exp(s2) + t2
        s1, t1 = self._st(self.net2, y2, c)
        y1 = x1 * torch.exp(s1) + t1
        return torch.cat((y1, y2), dim=-1), s1.sum(-1) + s2.sum(-1)

    def inverse(self, y: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        y1, y2 = y[:, : self.d1], y[:, self.d1 :]
        s1, t1 = self._st(self.net2, y2, c)
        x1 = (y1 - t1) * torch.exp(-s1)
        s2, t2 = self._st(self.net1, x1, c)
        x2 = (y2 - t2) * torch.exp(-s2)
        return torch.cat((x1, x2), dim=-1)


class KnfFlow(nn.Module):
    """Conditional flow x ∈ R^dim ↔ z ∈ R^dim given a condition c ∈ R^cond_dim."""

    def __init__(
        self, dim: int, cond_dim: int, n_layers: int, hidden: int, n_hidden: int, clamp: float, perm_seed: int = 0
    ):
        super().__init__()
        self.dim, self.cond_dim = dim, cond_dim
        self.couplings = nn.ModuleList(GlowCoupling(dim, cond_dim, hidden, n_hidden, clamp) for _ in range(n_layers))
        for i in range(n_layers):  # fixed permutation i is seeded by i, as IKFlow's PermuteRandom(seed=i)
            perm = torch.randperm(dim, generator=torch.Generator().manual_seed(perm_seed + i))
            self.register_buffer(f"perm{i}", perm)
            self.register_buffer(f"inv{i}", torch.argsort(perm))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x → (z, log|det ∂z/∂x|)."""
        logdet = x.new_zeros(x.shape[0])
        for i, block in enumerate(self.couplings):
            x, ld = block(x[:, getattr(self, f"perm{i}")], c)
            logdet = logdet + ld
        return x, logdet

    def coupling(self, i: int) -> GlowCoupling:
        """Coupling ``i`` as what it is: indexing an ``nn.ModuleList`` is typed as a plain ``nn.Module``."""
        return cast(GlowCoupling, self.couplings[i])

    def inverse(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """z → x (the decoding direction)."""
        for i in reversed(range(len(self.couplings))):
            z = self.coupling(i).inverse(z, c)[:, getattr(self, f"inv{i}")]
        return z

    def nll(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Per-sample negative log-likelihood under the standard-normal base (nats, incl. log 2π)."""
        z, logdet = self(x, c)
        return 0.5 * (z * z).sum(-1) + 0.5 * self.dim * math.log(2 * math.pi) - logdet
