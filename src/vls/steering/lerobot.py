"""Steer a LeRobot policy in place: `attach` hooks its sampler, `detach` restores it.
(Here, not under policies/: it runs the steering, and policies/ must not import steering.)

    steering = attach(policy, reward, preset("vls", particles=8), postprocessor=post)
    action = post(policy.select_action(pre(observation)))  # steered; queue, processors as usual
    steering.last_results                                  # SteeringResult per observation
    steering.detach()                                      # the policy is as it was

One instance attribute is set on the policy's inner model, and removed on detach:

- DiffusionPolicy: `policy.diffusion.conditional_sample` (the DDPM / DDIM loop);
- SmolVLA, PI0, PI05: `policy.model.sample_actions` (the prefix pass plus the Euler loop).

Everything around it runs as LeRobot wrote it: `select_action`'s observation and action queues,
`n_action_steps`, the un-padding and the pre/post-processor pipelines. Each observation in the
batch gets its own `steer()` call with `config.particles` particles sharing that observation's
condition (DiffusionPolicy's global_cond, the flow policies' vision-language prefix and KV cache).

The reward takes actions in real units, `[B, T', D]` (see `vls.policies.lerobot.units`): the
postprocessor's unnormalisation, padding removed, from the current step on. RNG: with
`generator=None` (the default) every draw comes from torch's global RNG in LeRobot's own order
(initial noise, then each DDPM step), so with guidance off and one particle a steered
`select_action` after `torch.manual_seed(s)` returns exactly LeRobot's unsteered one.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from vls.policies.base import PolicyError
from vls.policies.lerobot import make_view
from vls.policies.lerobot.diffusion import LeRobotDiffusion
from vls.policies.lerobot.units import ActionUnits, find_unnormaliser
from vls.steering import SteeringConfig, SteeringResult, steer
from vls.steering.guidance import Reward

_MARK = "_vls_steering"  # set on the hooked model while attached: one steering at a time


class LeRobotSteering:
    """The steering attached to one LeRobot policy. `reward`, `config`, `guidance_scale` (None:
    the config's) and `generator` may be changed between chunks (the controller's lambda_t)."""

    def __init__(self, policy: Any, reward: Reward, config: SteeringConfig, *,
                 postprocessor: Any, guidance_scale: float | None = None, eta: float = 0.0,
                 generator: torch.Generator | None = None) -> None:
        if not isinstance(config, SteeringConfig):
            raise PolicyError(f"config must be a SteeringConfig, got {type(config).__name__}")
        if not callable(reward):
            raise PolicyError("reward must be callable: actions [B, T, D] -> [B]")
        self.policy = policy
        self.view = make_view(policy, eta=eta)
        unnormalise = None if postprocessor is None else find_unnormaliser(postprocessor)
        self.units: ActionUnits = self.view.units(unnormalise)
        self.reward = reward
        self.config = config
        self.guidance_scale = guidance_scale
        self.generator = generator
        self.last_results: list[SteeringResult] = []
        self.chunks = 0  # sampler calls (one per action chunk, for the whole observation batch)
        self._model = self.view.model
        self._hook = "conditional_sample" if isinstance(self.view, LeRobotDiffusion) \
            else "sample_actions"
        self._saved: dict[str, Any] = {}
        self._attached = False

    # -- hooking -----------------------------------------------------------------------------
    @property
    def attached(self) -> bool:
        return self._attached

    def attach(self) -> LeRobotSteering:
        model = self._model
        if getattr(model, _MARK, None) is not None:
            raise PolicyError("this policy already has a steering attached: detach it first")
        if self._hook in model.__dict__:  # e.g. a torch.compile'd sample_actions: keep it
            self._saved[self._hook] = model.__dict__[self._hook]
        hook = self._conditional_sample if self._hook == "conditional_sample" \
            else self._sample_actions
        model.__dict__[self._hook] = hook
        model.__dict__[_MARK] = self
        self._attached = True
        return self

    def detach(self) -> None:
        """Remove the hook: the policy's model has exactly its own attributes again."""
        if not self._attached:
            return
        model = self._model
        del model.__dict__[self._hook]
        del model.__dict__[_MARK]
        if self._hook in self._saved:
            model.__dict__[self._hook] = self._saved.pop(self._hook)
        self._attached = False

    def __enter__(self) -> LeRobotSteering:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.detach()

    # -- sampling ----------------------------------------------------------------------------
    def to_real(self, x: Tensor) -> Tensor:
        """The policy's chunk `[B, T, D_model]` as the reward sees it: `[B, T', D]`."""
        return self.units.to_real(x)

    def _steer(self, conditions: list[Any], generator: torch.Generator | None = None) -> Tensor:
        reward = self.units.reward(self.reward)
        gen = self.generator if self.generator is not None else generator
        results = [steer(self.view, c, reward, self.config, gen,
                         guidance_scale=self.guidance_scale) for c in conditions]
        self.last_results = results
        self.chunks += 1
        return torch.stack([r.chunk for r in results])

    def _conditional_sample(self, batch_size: int, global_cond: Tensor | None = None,
                            generator: torch.Generator | None = None,
                            noise: Tensor | None = None) -> Tensor:
        if noise is not None:
            raise PolicyError("conditional_sample was given noise=...: a steered policy draws "
                              "its own")
        if global_cond is None:
            return self._steer([None] * batch_size, generator)
        return self._steer([global_cond[e:e + 1] for e in range(batch_size)], generator)

    def _sample_actions(self, *args: Any, **kwargs: Any) -> Tensor:
        return self._steer(self.view.encode_call(*args, **kwargs))


def attach(policy: Any, reward: Reward, config: SteeringConfig, *, postprocessor: Any,
           guidance_scale: float | None = None, eta: float = 0.0,
           generator: torch.Generator | None = None) -> LeRobotSteering:
    """Steer `policy` (LeRobot DiffusionPolicy, SmolVLA, PI0, PI05) until `.detach()`.

    `reward(actions [B, T', D]) -> [B]` in [0, 1], actions in real units. `postprocessor` is the
    policy's LeRobot postprocessor pipeline (its unnormaliser gives the real units), or None when
    the policy's actions are not normalised. `eta` > 0: a stochastic sampler (DDIM eta / flow
    noise injection) for FK resampling; 0 keeps LeRobot's own sampler. Move the policy to its
    device before attaching (the view records the device and dtype of its parameters).
    """
    return LeRobotSteering(policy, reward, config, postprocessor=postprocessor,
                           guidance_scale=guidance_scale, eta=eta, generator=generator).attach()
