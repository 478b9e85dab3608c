"""Feynman-Kac (FK) resampling of the particle batch (Singhal et al. 2025; the VLS paper Eq. 6).

Each particle i carries a log-weight log w_i, accumulated since the last resampling from
potentials G_i^k = exp(fk_lambda * phi_i^k), phi built from the rewards r_i^k = R(x0_hat_i^k) at the
levels seen so far:
  current  phi^k = r^k                      (the paper's G = exp(R))
  max      phi^k = max_{k' <= k} r^{k'}
  sum      phi^k = sum_{k' <= k} r^{k'}
  diff     phi^k = r^k - r^{k-1}, r^{-1} = 0 (telescopes: the weights' product over the whole
           run is exp(fk_lambda * R(x_final)), so the weighted particles target
           p(x) * exp(fk_lambda * R(x)); the others are stronger, earlier tilts with no such claim)
Normalised weights w_i = exp(log w_i) / sum_j exp(log w_j); effective sample size
ESS = 1 / sum_i w_i^2. Resampling draws B ancestor indices from w (multinomial, as in the paper,
or systematic: one uniform u, points (u + j) / B), copies each particle's state, and resets the
log-weights to 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


def normalized_weights(log_w: Tensor) -> Tensor:
    """softmax of the log-weights `[B]` (max-subtracted, so large potentials do not overflow)."""
    return torch.softmax(log_w.double(), dim=0)


def effective_sample_size(log_w: Tensor) -> float:
    """ESS = 1 / sum_i w_i^2, in [1, B]."""
    w = normalized_weights(log_w)
    return float(1.0 / (w * w).sum())


def systematic_indices(weights: Tensor, u: float) -> Tensor:
    """Ancestors for points (u + j) / B, j = 0..B-1, u in [0, 1): deterministic given u."""
    b = weights.shape[0]
    cdf = torch.cumsum(weights.double(), dim=0)
    cdf[-1] = 1.0
    points = (u + torch.arange(b, dtype=torch.float64)) / b
    return torch.searchsorted(cdf, points, right=True).clamp_max(b - 1)


def resample_indices(log_w: Tensor, method: str, generator: torch.Generator | None) -> Tensor:
    """B ancestor indices drawn according to the normalised weights."""
    w = normalized_weights(log_w)
    if method == "systematic":
        u = float(torch.rand((), generator=generator, dtype=torch.float64))
        return systematic_indices(w, u)
    return torch.multinomial(w, w.shape[0], replacement=True, generator=generator)


@dataclass
class FKState:
    """Per-particle log-weights and reward history `[B]` each."""

    log_w: Tensor
    last: Tensor  # r at the previous level (diff)
    best: Tensor  # running max (max)
    total: Tensor  # running sum (sum)

    @classmethod
    def start(cls, batch: int) -> FKState:
        z = torch.zeros(batch, dtype=torch.float64)
        return cls(z.clone(), z.clone(), torch.full_like(z, -torch.inf), z.clone())

    def update(self, r: Tensor, potential: str, lam: float) -> None:
        """Multiply in the potential of rewards r `[B]` at the current level."""
        r = r.detach().double()
        self.best = torch.maximum(self.best, r)
        self.total = self.total + r
        phi = {"current": r, "max": self.best, "sum": self.total, "diff": r - self.last}[potential]
        self.log_w = self.log_w + lam * phi
        self.last = r

    def reindex(self, idx: Tensor) -> None:
        """Keep the ancestors idx `[B]`; their weights restart at 1."""
        self.last, self.best, self.total = self.last[idx], self.best[idx], self.total[idx]
        self.log_w = torch.zeros_like(self.log_w)
