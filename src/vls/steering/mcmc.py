"""Inner MCMC refinement at one denoising level (ITPS "stochastic sampling", Alg. 1 inner loop).

At level i with sample x_i, repeat M - 1 times
    x_i <- renoise(update(x_i), i)
where `update` is the guided step from level i to i + 1 and `renoise` the forward transition
back to level i (diffusion: x_k = sqrt(abar_k / abar_prev) x_prev + sqrt(1 - abar_k / abar_prev) z;
flow: x_t = c x_t' + sqrt(t^2 - c^2 t'^2) z, c = (1 - t) / (1 - t')). The M-th update, made by the
caller, moves on to level i + 1. Without guidance each cycle leaves the level's marginal p_i
invariant (the denoiser's posterior step followed by the forward kernel); with guidance every
cycle adds one more guided step, at the cost of one more denoiser call. The paper uses M = 4 for
diffusion and M = 1 (no refinement) for flow.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from vls.policies.base import DenoisingPolicy


def refine_level(policy: DenoisingPolicy, x: Tensor, i: int, steps: int,
                 update: Callable[[Tensor], Tensor], generator: torch.Generator | None) -> Tensor:
    """x at level i after `steps - 1` cycles of update (to level i + 1) and re-noising back."""
    for _ in range(steps - 1):
        x_next = update(x)
        with torch.no_grad():
            x = policy.renoise(x_next, i, generator)
    return x
