"""Flow-matching policies in the pi0 / LeRobot convention, with an optional stochastic sampler.

Symbols (pi0, LeRobot `modeling_pi0.py`):
  t_i      = 1 - i / N, level i of N steps; t = 1 is noise, t = 0 the action
  x_t      = t * noise + (1 - t) * a          (interpolant)
  v        the network's velocity, trained towards (noise - a)
  Euler    x_{t + dt} = x_t + dt * v,  dt = -1 / N       (the unsteered pi0 sampler)
  x0_hat   = x_t - t * v                      (predicted action)
  eps_hat  = x_t + (1 - t) * v                (predicted noise)
  guided v v_hat = v - lambda * g: with time running from 1 to 0, the step x + dt * v_hat moves
           by +lambda * |dt| * g and so ascends R. (The VLS paper writes v + lambda * g for time
           running forward.)

Stochastic variant (eta > 0): the DDIM-style update for the interpolant x_t = alpha_t a + s_t noise
with alpha_t = 1 - t, s_t = t. From level t to t' < t,
  x_t' = alpha_t' * x0_hat + sqrt(s_t'^2 - sigma^2) * eps_hat + sigma * z,
  sigma = eta * s_t' * sqrt(1 - (alpha_t * s_t' / (alpha_t' * s_t))^2),
which keeps the interpolant's marginals (eta = 1 is the posterior q(x_t' | x_t, x0_hat), as DDPM),
and reduces exactly to the Euler step at eta = 0.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from vls.policies.base import (
    DenoiserNetwork,
    PolicyError,
    TimeConvention,
    broadcast_condition,
    check_chunk,
    run_unsteered,
)


class FlowMatchingPolicy:
    """A frozen velocity network sampled with N Euler steps from t = 1 to t = 0."""

    time_convention: TimeConvention = "flow-pi0"

    def __init__(self, network: DenoiserNetwork, num_steps: int, horizon: int, action_dim: int,
                 eta: float = 0.0) -> None:
        if num_steps < 1:
            raise PolicyError(f"num_steps must be >= 1, got {num_steps}")
        if not 0.0 <= eta <= 1.0:
            raise PolicyError(f"eta must be in [0, 1], got {eta}")
        self.network = network
        self.num_steps = num_steps
        self.horizon, self.action_dim = horizon, action_dim
        self.eta = float(eta)
        self.stochastic = self.eta > 0.0

    def t(self, i: int) -> float:
        """Flow time t_i = 1 - i / N at level i (level N, the end, is t = 0)."""
        if not 0 <= i <= self.num_steps:
            raise PolicyError(f"step index {i} outside 0..{self.num_steps}")
        return 1.0 - i / self.num_steps

    # -- DenoisingPolicy ----------------------------------------------------------------------
    def encode(self, observation: Any) -> Tensor | None:
        return self.network.encode(observation)

    def initial_noise(self, batch: int, generator: torch.Generator | None) -> Tensor:
        if batch < 1:
            raise PolicyError(f"batch must be >= 1, got {batch}")
        return torch.randn((batch, self.horizon, self.action_dim), generator=generator)

    def denoise(self, x: Tensor, i: int, condition: Tensor | None) -> Tensor:
        check_chunk(x, self.horizon, self.action_dim)
        time = torch.full((x.shape[0],), self.t(i), dtype=x.dtype)
        return self.network(x, time, broadcast_condition(condition, x.shape[0]))

    def predict_x0(self, x: Tensor, output: Tensor, i: int) -> Tensor:
        return x - self.t(i) * output  # x0_hat = x_t - t * v

    def guide(self, x: Tensor, output: Tensor, g: Tensor, scale: float, i: int) -> Tensor:
        return output - scale * g  # v_hat = v - lambda * g (time runs 1 -> 0)

    def step(self, x: Tensor, output: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        t, t_next = self.t(i), self.t(i + 1)
        if self.eta == 0.0:
            return x + (t_next - t) * output  # Euler, dt = -1 / N
        x0_hat = x - t * output
        eps_hat = x + (1.0 - t) * output
        sigma = self._sigma(t, t_next)
        z = torch.randn(x.shape, generator=generator, dtype=x.dtype)
        return ((1.0 - t_next) * x0_hat + math.sqrt(max(0.0, t_next**2 - sigma**2)) * eps_hat
                + sigma * z)

    def _sigma(self, t: float, t_next: float) -> float:
        if t_next <= 0.0:
            return 0.0
        ratio = ((1.0 - t) * t_next) / ((1.0 - t_next) * t)
        return self.eta * t_next * math.sqrt(max(0.0, 1.0 - ratio**2))

    def renoise(self, x_next: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        # Forward transition from t' = t_{i+1} back to t = t_i > t':
        # x_t = c * x_t' + sqrt(t^2 - c^2 t'^2) * z,  c = (1 - t) / (1 - t')
        t, t_next = self.t(i), self.t(i + 1)
        c = (1.0 - t) / (1.0 - t_next)
        z = torch.randn(x_next.shape, generator=generator, dtype=x_next.dtype)
        return c * x_next + math.sqrt(max(0.0, t**2 - (c * t_next) ** 2)) * z

    def sample(self, condition: Any, batch: int = 1,
               generator: torch.Generator | None = None) -> Tensor:
        return run_unsteered(self, condition, batch, generator)
