"""An exact "policy" for checking the samplers: an isotropic Gaussian mixture over action chunks.

Data a ~ sum_m pi_m N(mu_m, sd_m^2 I) over chunks `[T, D]`. Both conventions noise it linearly,
x = alpha * a + s * noise:  diffusion alpha = sqrt(abar_k), s = sqrt(1 - abar_k);
flow (pi0) alpha = 1 - t, s = t.  Then x | m ~ N(alpha mu_m, (alpha^2 sd_m^2 + s^2) I) and the
posterior means are closed-form:
  E[a | x, m]     = mu_m + alpha sd_m^2 / (alpha^2 sd_m^2 + s^2) * (x - alpha mu_m)
  E[noise | x, m] = (x - alpha E[a | x, m]) / s
  E[. | x]        = sum_m gamma_m(x) E[. | x, m],  gamma_m = posterior responsibility of m.
The exact epsilon is E[noise | x]; the exact velocity (target noise - a) is E[noise - a | x].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn


class GaussianMixture:
    """Mixture over chunks `[T, D]`: `means [M, T, D]`, `stds [M]`, `weights [M]` (sum 1)."""

    def __init__(self, means: Tensor | Sequence, stds: Tensor | Sequence,
                 weights: Tensor | Sequence) -> None:
        self.means = torch.as_tensor(means, dtype=torch.float64)
        self.stds = torch.as_tensor(stds, dtype=torch.float64)
        self.weights = torch.as_tensor(weights, dtype=torch.float64)
        m = (len(self.means),)
        if self.means.dim() != 3 or self.stds.shape != m or self.weights.shape != m:
            raise ValueError("means must be [M, T, D], stds and weights [M]")
        if (self.stds <= 0).any() or (self.weights <= 0).any():
            raise ValueError("stds and weights must be positive")
        self.weights = self.weights / self.weights.sum()

    @property
    def horizon(self) -> int:
        return self.means.shape[1]

    @property
    def action_dim(self) -> int:
        return self.means.shape[2]

    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """n exact samples `[n, T, D]` and their component indices `[n]`."""
        m = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        z = torch.randn((n, *self.means.shape[1:]), generator=generator, dtype=torch.float64)
        return self.means[m] + self.stds[m, None, None] * z, m

    def posterior(self, x: Tensor, alpha: Tensor, s: Tensor) -> tuple[Tensor, Tensor]:
        """`(E[a | x], E[noise | x])` for x `[B, T, D]`, alpha and s `[B]` (s > 0)."""
        xd = x.double()
        alpha, s = alpha.double()[:, None], s.double()[:, None]  # [B, 1]
        var = alpha**2 * self.stds[None, :] ** 2 + s**2  # [B, M]
        diff = xd[:, None] - alpha[..., None, None] * self.means[None]  # [B, M, T, D]
        n = diff[0, 0].numel()
        logp = (torch.log(self.weights)[None] - 0.5 * n * torch.log(2 * math.pi * var)
                - 0.5 * diff.pow(2).flatten(2).sum(-1) / var)
        gamma = torch.softmax(logp, dim=1)  # [B, M]
        gain = (alpha * self.stds[None] ** 2 / var)[..., None, None]  # [B, M, 1, 1]
        a_m = self.means[None] + gain * diff
        noise_m = (xd[:, None] - alpha[..., None, None] * a_m) / s[..., None, None]
        w = gamma[..., None, None]
        return (w * a_m).sum(1).to(x.dtype), (w * noise_m).sum(1).to(x.dtype)


class MixtureEpsilonNetwork(nn.Module):
    """Exact epsilon of a GaussianMixture under a diffusers `alphas_cumprod` table."""

    def __init__(self, mixture: GaussianMixture, alphas_cumprod: Tensor) -> None:
        super().__init__()
        self.mixture = mixture
        self.register_buffer("abar", alphas_cumprod.detach().double().clone())

    def encode(self, observation: Any) -> None:
        return None

    def forward(self, x: Tensor, time: Tensor, condition: Tensor | None = None) -> Tensor:
        abar = self.abar[time.long()]
        return self.mixture.posterior(x, abar.sqrt(), (1 - abar).sqrt())[1]


class MixtureVelocityNetwork(nn.Module):
    """Exact pi0-convention velocity E[noise - a | x_t] of a GaussianMixture."""

    def __init__(self, mixture: GaussianMixture) -> None:
        super().__init__()
        self.mixture = mixture

    def encode(self, observation: Any) -> None:
        return None

    def forward(self, x: Tensor, time: Tensor, condition: Tensor | None = None) -> Tensor:
        t = time.double().clamp_min(1e-12)
        a_hat, noise_hat = self.mixture.posterior(x, 1 - t, t)
        return noise_hat - a_hat
