"""LeRobot's DiffusionPolicy as a `DenoisingPolicy` ("diffusion-epsilon").

LeRobot's `DiffusionModel.conditional_sample(batch_size, global_cond, generator, noise)` is

    sample = randn([B, horizon, action_dim], dtype, device, generator)
    noise_scheduler.set_timesteps(num_inference_steps)
    for k in noise_scheduler.timesteps:
        eps = unet(sample, full([B], k, long), global_cond=global_cond)
        sample = noise_scheduler.step(eps, k, sample, generator=generator).prev_sample

The view below runs exactly these calls, one level at a time, on its own copy of the policy's
DDPM / DDIM scheduler (so sampling never touches the policy's). The condition is `global_cond`
(`[1, C]`: state, image features and environment state of the `n_obs_steps` observations),
computed once per chunk by LeRobot's own `_prepare_global_conditioning` and shared by every
particle as a view. The math of x0_hat, guidance, DDIM eta and re-noising is
`vls.policies.diffusion.DiffusionPolicy`'s.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from vls.policies.base import PolicyError, broadcast_condition, check_chunk
from vls.policies.diffusion import DiffusionPolicy
from vls.policies.lerobot.units import ActionUnits, Unnormalise


def diffusion_model(policy: Any) -> Any:
    """The `DiffusionModel` of a LeRobot DiffusionPolicy (or the model itself)."""
    model = getattr(policy, "diffusion", policy)
    for attr in ("conditional_sample", "unet", "noise_scheduler", "num_inference_steps"):
        if not hasattr(model, attr):
            raise PolicyError(f"{type(policy).__name__} is not a LeRobot DiffusionPolicy "
                              f"(its model has no {attr!r})")
    return model


class LeRobotUnet:
    """LeRobot's DiffusionPolicy unet as a vls `DenoiserNetwork` (condition = its global_cond)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def encode(self, batch: Any) -> Tensor:
        return self.model._prepare_global_conditioning(batch)

    def __call__(self, x: Tensor, time: Tensor, condition: Tensor | None) -> Tensor:
        # vls passes the integer timestep as a float; LeRobot passes it as long
        return self.model.unet(x, time.long(), global_cond=condition)


class LeRobotDiffusion(DiffusionPolicy):
    """A frozen LeRobot DiffusionPolicy, one denoising step at a time.

    `eta` > 0 makes a DDIM policy stochastic (DDIM's eta; LeRobot samples with eta = 0), which FK
    resampling needs. A DDPM policy is stochastic as it is. `encode(batch)` takes what LeRobot's
    `generate_actions` takes: `observation.state [B, n_obs_steps, S]` and the images /
    environment state, stacked over the observation window.
    """

    def __init__(self, policy: Any, eta: float = 0.0) -> None:
        model = diffusion_model(policy)
        cfg = model.config
        if cfg.prediction_type != "epsilon":
            raise PolicyError(f"only epsilon prediction is supported, got {cfg.prediction_type!r}")
        # LeRobot's own scheduler and spacing (diffusers' default "leading"), so that base
        # equals select_action exactly: at its default num_inference_steps = num_train_timesteps
        # (100) every step is taken and sampling starts at the top, t = 99; at fewer steps
        # "leading" starts lower (t = 90 at 10 of 100), as LeRobot itself samples.
        super().__init__(LeRobotUnet(model), model.noise_scheduler, int(model.num_inference_steps),
                         horizon=cfg.horizon, action_dim=cfg.action_feature.shape[0], eta=eta,
                         strict_start=False)
        self.model = model
        self.n_obs_steps = cfg.n_obs_steps
        param = next(model.parameters())
        self.device, self.dtype = param.device, param.dtype

    def units(self, unnormalise: Unnormalise | None) -> ActionUnits:
        """Real actions from the current step on: `[B, horizon - n_obs_steps + 1, D]`."""
        return ActionUnits(self.n_obs_steps - 1, self.action_dim, unnormalise)

    def initial_noise(self, batch: int, generator: torch.Generator | None) -> Tensor:
        if batch < 1:
            raise PolicyError(f"batch must be >= 1, got {batch}")
        return torch.randn((batch, self.horizon, self.action_dim), dtype=self.dtype,
                           device=self.device, generator=generator)

    def denoise(self, x: Tensor, i: int, condition: Tensor | None) -> Tensor:
        check_chunk(x, self.horizon, self.action_dim)
        t = torch.full(x.shape[:1], self.timestep(i), dtype=torch.long, device=x.device)
        return self.model.unet(x, t, global_cond=broadcast_condition(condition, x.shape[0]))

    def renoise(self, x_next: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        ratio = self.abar(i) / self._abar_next[i]
        z = torch.randn(x_next.shape, generator=generator, dtype=x_next.dtype,
                        device=x_next.device)
        return math.sqrt(ratio) * x_next + math.sqrt(max(0.0, 1.0 - ratio)) * z
