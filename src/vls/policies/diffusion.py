"""Epsilon-prediction diffusion policies sampled with diffusers' DDPM and DDIM schedulers.

Symbols (DDPM / DDIM papers, diffusers `scheduling_ddim.py`):
  k_i           the scheduler's integer timestep at level i (descending, `scheduler.timesteps`)
  abar_k        `scheduler.alphas_cumprod[k]`, with abar_prev = final value after the last step
  x_k           = sqrt(abar_k) * x0 + sqrt(1 - abar_k) * eps                        (forward)
  x0_hat        = (x_k - sqrt(1 - abar_k) * eps) / sqrt(abar_k)                     (Tweedie)
  guided eps    eps_hat = eps - lambda * sqrt(1 - abar_k) * g,  g = grad of the reward R
                (classifier guidance, Dhariwal & Nichol; the VLS paper's Eq. 3): ascends R.

Timestep spacing: every sampler starts from pure noise at the top level k_0 = T - 1. diffusers'
default `"leading"` spacing starts at (N - 1) * (T // N): at N = 60 of T = 100 that is k = 59,
where a third of the signal is left, and the sampler draws from a wrong distribution without a
word. `make_scheduler` therefore uses `"trailing"` (Lin et al. 2024, "Common diffusion noise
schedules and sample steps are flawed"): k_i = round(T - i T / N) - 1, starting at T - 1 for
every N. `DiffusionPolicy` refuses a scheduler whose first timestep is below T - 1 (a user's
own, or a `"leading"` one at N < T), saying so; only the LeRobot adapter keeps LeRobot's own
setting, so that its base sampler equals `select_action` exactly. DDIM steps to the *next
timestep in the list* (k_{i+1}); diffusers' `DDIMScheduler.step` assumes k_i - T // N, which is
the next one only when the spacing is uniform, so where it is not (trailing at an N that does
not divide T) the same DDIM update (Song et al., Eq. 12, as diffusers writes it) runs here.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from diffusers.utils.torch_utils import randn_tensor
from torch import Tensor

from vls.policies.base import (
    DenoiserNetwork,
    PolicyError,
    TimeConvention,
    broadcast_condition,
    check_chunk,
    run_unsteered,
)

SPACINGS = ("trailing", "leading", "linspace")


def make_scheduler(kind: str, num_train_timesteps: int = 100,
                   beta_schedule: str = "squaredcos_cap_v2", clip_sample: bool = True,
                   timestep_spacing: str = "trailing") -> DDPMScheduler | DDIMScheduler:
    """The scheduler diffusion policies commonly use (Chi et al. 2023): cosine betas, clipped x0;
    `"trailing"` spacing, so that sampling starts at the top noise level for every step count."""
    cls = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler}.get(kind)
    if cls is None:
        raise PolicyError(f"unknown scheduler kind {kind!r}: expected 'ddpm' or 'ddim'")
    if timestep_spacing not in SPACINGS:
        raise PolicyError(f"timestep_spacing must be one of {SPACINGS}, got {timestep_spacing!r}")
    return cls(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
               clip_sample=clip_sample, prediction_type="epsilon",
               timestep_spacing=timestep_spacing)


class DiffusionPolicy:
    """A frozen epsilon-prediction denoiser plus a diffusers DDPM or DDIM scheduler.

    The scheduler is copied and its inference timesteps are set once here, so sampling never
    mutates the caller's scheduler. `eta` applies to DDIM only (0 = deterministic DDIM).
    `strict_start` (default) refuses timesteps that do not start at T - 1 (module docstring).
    """

    time_convention: TimeConvention = "diffusion-epsilon"

    def __init__(self, network: DenoiserNetwork, scheduler: DDPMScheduler | DDIMScheduler,
                 num_steps: int, horizon: int, action_dim: int, eta: float = 0.0,
                 strict_start: bool = True) -> None:
        if not isinstance(scheduler, DDPMScheduler | DDIMScheduler):
            raise PolicyError("scheduler must be a DDPMScheduler or DDIMScheduler, "
                              f"got {type(scheduler).__name__}")
        if scheduler.config.prediction_type != "epsilon":
            raise PolicyError("DiffusionPolicy expects an epsilon-prediction scheduler")
        if isinstance(scheduler, DDPMScheduler) and eta != 0.0:
            raise PolicyError("eta is a DDIM parameter; DDPM is always stochastic")
        if not 0.0 <= eta <= 1.0:
            raise PolicyError(f"eta must be in [0, 1], got {eta}")
        if num_steps < 1 or num_steps > scheduler.config.num_train_timesteps:
            raise PolicyError(f"num_steps must be in [1, {scheduler.config.num_train_timesteps}]")
        self.network = network
        self.scheduler = copy.deepcopy(scheduler)
        self.scheduler.set_timesteps(num_steps)
        self.num_steps = num_steps
        self.horizon, self.action_dim = horizon, action_dim
        self.eta = float(eta)
        self.is_ddim = isinstance(self.scheduler, DDIMScheduler)
        self.stochastic = (not self.is_ddim) or self.eta > 0.0
        ts = [int(t) for t in self.scheduler.timesteps]
        top = self.scheduler.config.num_train_timesteps - 1
        if strict_start and ts[0] != top:
            spacing = self.scheduler.config.timestep_spacing
            raise PolicyError(
                f"{spacing!r} timestep spacing at {num_steps} steps starts at t = {ts[0]}, below "
                f"the top noise level t = {top}: sampling would start from noise where signal is "
                "left and draw from a wrong distribution. Use timestep_spacing='trailing' "
                "(make_scheduler's default) or a step count whose first timestep is the top")
        abar = self.scheduler.alphas_cumprod
        # abar at each level i and after it (level i + 1); the last "next" is the clean end.
        self._timesteps = ts
        self._prev = ts[1:] + [-1]  # k_{i+1}: where level i's step lands (-1 = the clean end)
        stride = self.scheduler.config.num_train_timesteps // num_steps
        # diffusers' DDIM step lands on k_i - T // N: right only for uniform spacing
        self._diffusers_ddim = all(p == t - stride or (p < 0 and t - stride < 0)
                                   for t, p in zip(ts, self._prev, strict=True))
        self._abar = [float(abar[t]) for t in ts]
        self._abar_next = [float(abar[p]) if p >= 0 else self._final_abar() for p in self._prev]

    # -- schedule helpers -------------------------------------------------------------------
    def _final_abar(self) -> float:
        if self.is_ddim:
            return float(self.scheduler.final_alpha_cumprod)
        return 1.0  # DDPMScheduler uses `self.one` for prev_t < 0

    def timestep(self, i: int) -> int:
        """The scheduler's integer timestep k_i at level i."""
        self._check_level(i)
        return self._timesteps[i]

    def abar(self, i: int) -> float:
        """abar_k at level i."""
        self._check_level(i)
        return self._abar[i]

    def _check_level(self, i: int) -> None:
        if not 0 <= i < self.num_steps:
            raise PolicyError(f"step index {i} outside 0..{self.num_steps - 1}")

    # -- DenoisingPolicy ----------------------------------------------------------------------
    def encode(self, observation: Any) -> Tensor | None:
        return self.network.encode(observation)

    def initial_noise(self, batch: int, generator: torch.Generator | None) -> Tensor:
        if batch < 1:
            raise PolicyError(f"batch must be >= 1, got {batch}")
        return torch.randn((batch, self.horizon, self.action_dim), generator=generator)

    def denoise(self, x: Tensor, i: int, condition: Tensor | None) -> Tensor:
        check_chunk(x, self.horizon, self.action_dim)
        t = torch.full((x.shape[0],), float(self.timestep(i)), dtype=x.dtype)
        return self.network(x, t, broadcast_condition(condition, x.shape[0]))

    def predict_x0(self, x: Tensor, output: Tensor, i: int) -> Tensor:
        a = self.abar(i)
        x0 = (x - math.sqrt(1.0 - a) * output) / math.sqrt(a)
        if self.scheduler.config.clip_sample:  # as the scheduler's own step does
            r = self.scheduler.config.clip_sample_range
            x0 = x0.clamp(-r, r)
        return x0

    def guide(self, x: Tensor, output: Tensor, g: Tensor, scale: float, i: int) -> Tensor:
        # eps_hat = eps - lambda * sqrt(1 - abar_k) * g   (ascends R)
        a = self.abar(i)
        eps_hat = output - scale * math.sqrt(1.0 - a) * g
        if not self.scheduler.config.clip_sample:
            return eps_hat
        # With clip_sample the scheduler clips x0_hat(eps_hat), but DDIM's direction term keeps
        # sqrt(1 - abar_prev) * eps_hat: once x0_hat saturates, that term alone carries the
        # guidance, with the opposite sign, and the step descends R. Re-derive eps from the
        # clipped x0_hat (what `use_clipped_model_output=True` does) so both terms agree:
        # eps = (x_k - sqrt(abar_k) * clip(x0_hat)) / sqrt(1 - abar_k).
        x0 = self.predict_x0(x, eps_hat, i)
        return (x - math.sqrt(a) * x0) / math.sqrt(1.0 - a)

    def step(self, x: Tensor, output: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        t = self.timestep(i)
        if self.is_ddim and not self._diffusers_ddim:
            return self._ddim_step(x, output, i, generator)
        if self.is_ddim:
            out = self.scheduler.step(output, t, x, eta=self.eta, generator=generator)
        else:  # DDPMScheduler.previous_timestep follows the list for any spacing
            out = self.scheduler.step(output, t, x, generator=generator)
        return out.prev_sample

    def _ddim_step(self, x: Tensor, eps: Tensor, i: int, generator: torch.Generator | None
                   ) -> Tensor:
        """DDIM (Song et al. Eq. 12) from k_i to k_{i+1}, written as `DDIMScheduler.step` writes
        it (same dtypes, clipping and noise draw), for spacings it would step wrongly."""
        s = self.scheduler
        if s.config.thresholding:
            raise PolicyError("DDIM with thresholding needs uniform timestep spacing")
        t, prev = self._timesteps[i], self._prev[i]
        a_t = s.alphas_cumprod[t]  # abar_k
        a_prev = s.alphas_cumprod[prev] if prev >= 0 else s.final_alpha_cumprod  # abar_{k'}
        b_t = 1 - a_t
        x0 = (x - b_t ** 0.5 * eps) / a_t ** 0.5  # x0_hat (Tweedie)
        if s.config.clip_sample:
            x0 = x0.clamp(-s.config.clip_sample_range, s.config.clip_sample_range)
        variance = ((1 - a_prev) / b_t) * (1 - a_t / a_prev)  # sigma^2 / eta^2
        std = self.eta * variance ** 0.5
        x_prev = a_prev ** 0.5 * x0 + (1 - a_prev - std ** 2) ** 0.5 * eps
        if self.eta > 0:
            x_prev = x_prev + std * randn_tensor(eps.shape, generator=generator,
                                                 device=eps.device, dtype=eps.dtype)
        return x_prev

    def renoise(self, x_next: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        # Forward transition from level i+1 back to level i:
        # x_k = sqrt(abar_k / abar_prev) * x_prev + sqrt(1 - abar_k / abar_prev) * z
        ratio = self.abar(i) / self._abar_next[i]
        z = torch.randn(x_next.shape, generator=generator, dtype=x_next.dtype)
        return math.sqrt(ratio) * x_next + math.sqrt(max(0.0, 1.0 - ratio)) * z

    def sample(self, condition: Any, batch: int = 1,
               generator: torch.Generator | None = None) -> Tensor:
        return run_unsteered(self, condition, batch, generator)
