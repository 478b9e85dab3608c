"""The `DenoisingPolicy` protocol: what the steering engine needs from a frozen policy.

A policy generates an action chunk `x` of shape `[B, T, D]` (B particles, horizon T, action
dimension D, in the policy's *normalised* action units) by `num_steps` denoiser calls. The steering
engine drives the loop itself, one step at a time, so every method takes the step index
`i in 0 .. num_steps - 1`, where `i = 0` is the noisiest level and `i = num_steps - 1` the last
update, which produces the clean chunk.

Time conventions (each policy states its own in `time_convention`):

- `"diffusion-epsilon"`: DDPM / DDIM, epsilon prediction. Level i is the scheduler's integer
  timestep `k_i` (descending), `x_k = sqrt(abar_k) * x0 + sqrt(1 - abar_k) * eps`.
- `"flow-pi0"`: flow matching as in LeRobot's pi0 / pi0.5 / SmolVLA. Level i is `t_i = 1 - i / N`
  (1 = noise, 0 = action), `x_t = t * noise + (1 - t) * a`, velocity target `noise - a`,
  Euler step `dt = -1 / N`.

The condition (observation encoding) is computed once per chunk by `encode` and shared by all
particles: `denoise` broadcasts it over the batch without copying.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

import torch
from torch import Tensor

TimeConvention = Literal["diffusion-epsilon", "flow-pi0"]


class PolicyError(ValueError):
    """A policy was called with inputs it cannot use (shapes, step index, condition)."""


@runtime_checkable
class DenoiserNetwork(Protocol):
    """The learned part of a policy: observation encoder and denoiser.

    `encode(observation) -> condition`, a tensor `[1, C]` (or `None` for unconditional models).
    `forward(x [B, T, D], time [B], condition [B, C] | None) -> [B, T, D]`: epsilon for diffusion
    (time = integer timestep as float), velocity for flow (time = t in [0, 1]).
    """

    def encode(self, observation: Any) -> Tensor | None: ...

    def __call__(self, x: Tensor, time: Tensor, condition: Tensor | None) -> Tensor: ...


@runtime_checkable
class DenoisingPolicy(Protocol):
    """One frozen diffusion or flow policy, exposed one denoising step at a time."""

    horizon: int  # T
    action_dim: int  # D
    num_steps: int  # denoiser calls of the unsteered sampler per chunk
    time_convention: TimeConvention
    stochastic: bool  # True when `step` injects noise (DDPM, DDIM eta > 0, flow eta > 0)

    def encode(self, observation: Any) -> Any:
        """Condition for one chunk, computed once and shared by every particle."""
        ...

    def initial_noise(self, batch: int, generator: torch.Generator | None) -> Tensor:
        """x at level 0: standard normal `[B, T, D]`."""
        ...

    def denoise(self, x: Tensor, i: int, condition: Any) -> Tensor:
        """One denoiser call at level i: epsilon or velocity, `[B, T, D]`."""
        ...

    def predict_x0(self, x: Tensor, output: Tensor, i: int) -> Tensor:
        """The predicted clean chunk from x at level i and the denoiser output, `[B, T, D]`."""
        ...

    def guide(self, x: Tensor, output: Tensor, g: Tensor, scale: float, i: int) -> Tensor:
        """The denoiser output at x (level i) changed so that the step ascends a reward whose
        gradient is g, with strength `scale` (lambda)."""
        ...

    def step(self, x: Tensor, output: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        """The update from level i to level i + 1 (the clean chunk after the last step)."""
        ...

    def renoise(self, x_next: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        """Forward-noise a sample at level i + 1 back to level i (inner MCMC)."""
        ...

    def sample(self, condition: Any, batch: int = 1,
               generator: torch.Generator | None = None) -> Tensor:
        """The unsteered sampler, exactly what a user of the policy runs: `[B, T, D]`."""
        ...


def run_unsteered(policy: DenoisingPolicy, condition: Any, batch: int,
                  generator: torch.Generator | None) -> Tensor:
    """The plain sampling loop shared by every policy: noise, then `num_steps` updates."""
    if batch < 1:
        raise PolicyError(f"batch must be >= 1, got {batch}")
    x = policy.initial_noise(batch, generator)
    with torch.no_grad():
        for i in range(policy.num_steps):
            x = policy.step(x, policy.denoise(x, i, condition), i, generator)
    return x


def check_chunk(x: Tensor, horizon: int, action_dim: int, what: str = "x") -> None:
    """Raise a PolicyError unless x is a `[B, T, D]` tensor of this policy's T and D."""
    if not isinstance(x, Tensor) or x.dim() != 3 or tuple(x.shape[1:]) != (horizon, action_dim):
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise PolicyError(f"{what} must have shape [B, {horizon}, {action_dim}], got {shape}")


def broadcast_condition(condition: Tensor | None, batch: int) -> Tensor | None:
    """Share a `[1, C]` (or `[C]`) condition over B particles as a view; `[B, C]` passes through."""
    if condition is None:
        return None
    if condition.dim() == 1:
        condition = condition.unsqueeze(0)
    if condition.shape[0] == batch:
        return condition
    if condition.shape[0] != 1:
        raise PolicyError(
            f"condition batch {condition.shape[0]} does not match the particle batch {batch}"
        )
    return condition.expand(batch, *condition.shape[1:])
