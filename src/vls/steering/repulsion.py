"""Particle repulsion: keep the batch of proposals apart in the early denoising steps.

The paper (Sec. 4.2.1, after TDP and particle guidance) writes
    g_RBF[i] = grad_{a_i} sum_{j != i} 1 / (||a_i - a_j|| + eps).
Read as a reward to ascend, that gradient *attracts* particles. Here it is a potential to descend:
    U = sum_{i != j} 1 / (d_ij + eps),   d_ij = ||a_i - a_j|| / sqrt(T D)   (RMS distance),
    g_rep[i] = -dU/da_i = 2 sum_{j != i} (a_i - a_j) / ((d_ij + eps)^2 d_ij T D),
pointing away from the other particles. Identical particles (d = 0, e.g. copies after FK
resampling) exert no force on each other: their direction is undefined and noise separates them.
Each particle's g_rep is scaled to unit RMS, so `repulsion_scale` alone sets the step, and it is
applied through the policy's guidance equation like the reward gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor


def pairwise_rms_distance(x: Tensor) -> Tensor:
    """`[B, T, D]` -> `[B, B]` distances ||x_i - x_j|| / sqrt(T D)."""
    flat = x.flatten(1)
    return torch.cdist(flat, flat) / flat.shape[1] ** 0.5


def mean_pairwise_distance(x: Tensor) -> float:
    """Mean RMS distance over pairs i < j (the batch's spread); 0 for a single particle."""
    b = x.shape[0]
    if b < 2:
        return 0.0
    d = pairwise_rms_distance(x.detach())
    return float(d.sum() / (b * (b - 1)))


def repulsion_gradient(x: Tensor, eps: float) -> Tensor:
    """-dU/dx for U = sum_{i != j} 1 / (d_ij + eps), each particle's result at unit RMS."""
    b = x.shape[0]
    if b < 2:
        return torch.zeros_like(x)
    flat = x.detach().flatten(1)  # [B, n]
    n = flat.shape[1]
    diff = flat[:, None, :] - flat[None, :, :]  # [B, B, n], a_i - a_j
    d = diff.norm(dim=-1) / n**0.5  # [B, B]
    coef = torch.where(d > 0, 2.0 / ((d + eps) ** 2 * d.clamp_min(1e-30) * n), torch.zeros_like(d))
    g = (coef[..., None] * diff).sum(dim=1)  # [B, n]
    rms = g.pow(2).mean(dim=1, keepdim=True).sqrt()
    g = g / torch.where(rms > 0, rms, torch.ones_like(rms))
    return g.view_as(x)
