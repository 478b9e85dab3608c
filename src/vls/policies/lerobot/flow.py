"""LeRobot's flow policies (SmolVLA, PI0, PI05) as a `DenoisingPolicy` ("flow-pi0").

Their `model.sample_actions(images, masks, tokens, ..., noise=None)` is

    noise = self.sample_noise([B, chunk_size, max_action_dim], device)       # if not given
    prefix = the vision-language prefix: embeddings, pad masks, its KV cache  # one VLM pass
    dt = -1 / N
    for step in range(N):
        t = 1.0 + step * dt
        v = self.denoise_step(x_t=x, timestep=full([B], t),
                              prefix_pad_masks=..., past_key_values=...)
        x = x + dt * v                                                       # Euler

The view reproduces that loop bit for bit (the same float arithmetic for t and dt). The prefix is
obtained from LeRobot's own `sample_actions`, run once with `sample_noise` returning zeros (no RNG
drawn) and `denoise_step` replaced, for that call only, by a stub that records its keyword
arguments and stops the loop. Those arguments (other than `x_t` and `timestep`) are the condition:
the prefix's pad masks (and PI0's state), computed once per chunk and shared by all particles as
expanded views, and its KV cache (a transformers `Cache`), repeated over the particles, so each
denoiser call runs only the action expert.

`eta` > 0 selects `vls.policies.flow`'s stochastic variant (needed by FK resampling); at eta = 0 the
step is LeRobot's Euler update.

Tested on lerobot 0.7.1: SmolVLA, PI0 and PI05 (their `denoise_step` is called by keyword).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from vls.policies.base import PolicyError, check_chunk
from vls.policies.flow import FlowMatchingPolicy
from vls.policies.lerobot.units import ActionUnits, Unnormalise


def flow_model(policy: Any) -> Any:
    """The flow model (`VLAFlowMatching`, `PI0Pytorch`, ...) of a LeRobot policy, or itself."""
    model = getattr(policy, "model", policy)
    for attr in ("sample_actions", "denoise_step", "sample_noise", "config"):
        if not hasattr(model, attr):
            raise PolicyError(f"{type(policy).__name__} is not a LeRobot flow policy (SmolVLA, "
                              f"PI0, PI05): its model has no {attr!r}")
    return model


def _num_steps(cfg: Any) -> int:
    for name in ("num_steps", "num_inference_steps"):  # SmolVLA | PI0, PI05
        n = getattr(cfg, name, None)
        if isinstance(n, int):
            return n
    raise PolicyError("the flow policy's config has neither num_steps nor num_inference_steps")


# -- the prefix: denoise_step's arguments other than x_t and timestep ------------------------------
def _map_batch(obj: Any, tensor_fn: Callable[[Tensor], Tensor],
               cache_fn: Callable[[Any], Any]) -> Any:
    if isinstance(obj, Tensor):
        return tensor_fn(obj)
    if isinstance(obj, dict):
        return {k: _map_batch(v, tensor_fn, cache_fn) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_map_batch(v, tensor_fn, cache_fn) for v in obj)
    if obj is None or isinstance(obj, int | float | bool | str):
        return obj
    return cache_fn(obj)


def _expand(kwargs: dict[str, Any], b: int) -> dict[str, Any]:
    """Batch-1 arguments shared over b particles (tensors as expanded views)."""

    def tensor(t: Tensor) -> Tensor:
        return t.expand(b, *t.shape[1:]) if t.dim() > 0 and t.shape[0] == 1 else t

    def cache(c: Any) -> Any:  # transformers' Cache objects (PI0 / PI05)
        if not hasattr(c, "batch_repeat_interleave"):
            raise PolicyError(f"cannot share a {type(c).__name__} over particles")
        c = copy.deepcopy(c)
        c.batch_repeat_interleave(b)
        return c

    return _map_batch(kwargs, tensor, cache)


def _select(kwargs: dict[str, Any], e: int, batch: int) -> dict[str, Any]:
    """Row e of arguments computed for a batch of `batch` observations."""

    def tensor(t: Tensor) -> Tensor:
        return t[e:e + 1] if t.dim() > 0 and t.shape[0] == batch else t

    def cache(c: Any) -> Any:
        if not hasattr(c, "batch_select_indices"):
            raise PolicyError(f"cannot split a {type(c).__name__} by observation")
        c = copy.deepcopy(c)
        c.batch_select_indices(torch.tensor([e]))
        return c

    return _map_batch(kwargs, tensor, cache)


@dataclass
class FlowPrefix:
    """The condition of one observation: `denoise_step`'s prefix arguments at batch 1."""

    kwargs: dict[str, Any]
    _shared: dict[int, dict[str, Any]] = field(default_factory=dict, repr=False)

    def for_batch(self, b: int) -> dict[str, Any]:
        if b == 1:
            return self.kwargs
        if b not in self._shared:
            self._shared[b] = _expand(self.kwargs, b)
        return self._shared[b]


class _Captured(Exception):
    def __init__(self, kwargs: dict[str, Any]) -> None:
        super().__init__("denoise_step captured")
        self.kwargs = kwargs


def capture_prefixes(model: Any, sample_actions: Callable[..., Tensor], args: tuple,
                     kwargs: dict[str, Any]) -> list[FlowPrefix]:
    """One FlowPrefix per observation of a `sample_actions(*args, **kwargs)` call."""
    if kwargs.get("noise") is not None:
        raise PolicyError("sample_actions was given noise=...: a steered policy draws its own")

    def zeros(shape: Any, device: Any) -> Tensor:
        return torch.zeros(tuple(shape), dtype=torch.float32, device=device)

    def record(*pos: Any, **kw: Any) -> Tensor:
        if pos:
            raise PolicyError("denoise_step was called with positional arguments: this LeRobot "
                              "version is not supported by vls.policies.lerobot")
        raise _Captured(kw)

    saved = {k: model.__dict__[k] for k in ("sample_noise", "denoise_step") if k in model.__dict__}
    model.sample_noise, model.denoise_step = zeros, record
    try:
        sample_actions(*args, **{**kwargs, "noise": None})
    except _Captured as c:
        captured = c.kwargs
    else:
        raise PolicyError("sample_actions returned without calling denoise_step")
    finally:
        for k in ("sample_noise", "denoise_step"):
            del model.__dict__[k]
            if k in saved:
                model.__dict__[k] = saved[k]
    x_t = captured.pop("x_t")
    captured.pop("timestep")
    batch = x_t.shape[0]
    if batch == 1:
        return [FlowPrefix(captured)]
    return [FlowPrefix(_select(captured, e, batch)) for e in range(batch)]


class LeRobotFlow(FlowMatchingPolicy):
    """A frozen LeRobot flow policy, one Euler step at a time, in its padded action space.

    x is `[B, chunk_size, max_action_dim]`; the padding is removed for rewards by `units`.
    """

    def __init__(self, policy: Any, eta: float = 0.0) -> None:
        model = flow_model(policy)
        cfg = model.config
        if getattr(cfg, "adapt_to_pi_aloha", False):
            raise PolicyError("adapt_to_pi_aloha is not supported by vls.policies.lerobot")
        super().__init__(network=None, num_steps=_num_steps(cfg), horizon=cfg.chunk_size,
                         action_dim=cfg.max_action_dim, eta=eta)
        self.model = model
        self.real_action_dim = cfg.action_feature.shape[0]
        self._dt = -1.0 / self.num_steps
        self._denoise_step = model.denoise_step  # bound before any hook is installed
        self._sample_actions = model.sample_actions
        param = next(model.parameters())
        self.device = param.device

    def units(self, unnormalise: Unnormalise | None) -> ActionUnits:
        """Real actions, padding removed: `[B, chunk_size, action_dim]`."""
        return ActionUnits(0, self.real_action_dim, unnormalise)

    def t(self, i: int) -> float:
        """t_i = 1.0 + i * dt, dt = -1 / N: LeRobot's float arithmetic (t_N = 0 exactly)."""
        if not 0 <= i <= self.num_steps:
            raise PolicyError(f"step index {i} outside 0..{self.num_steps}")
        return 0.0 if i == self.num_steps else 1.0 + i * self._dt

    def encode(self, observation: Any) -> FlowPrefix:
        """`observation = (args, kwargs)` of one `model.sample_actions` call on one observation."""
        args, kwargs = observation
        prefixes = self.encode_call(*args, **kwargs)
        if len(prefixes) != 1:
            raise PolicyError(f"encode takes one observation, got a batch of {len(prefixes)}")
        return prefixes[0]

    def encode_call(self, *args: Any, **kwargs: Any) -> list[FlowPrefix]:
        """The prefixes of a `sample_actions(*args, **kwargs)` call, one per observation."""
        n = kwargs.get("num_steps")
        if n is not None and n != self.num_steps:
            raise PolicyError(f"sample_actions(num_steps={n}) differs from the view's "
                              f"{self.num_steps} steps")
        rtc = getattr(self.model, "_rtc_enabled", None)
        if callable(rtc) and rtc():
            raise PolicyError("real-time chunking (RTC) is not supported while steering")
        return capture_prefixes(self.model, self._sample_actions, args, kwargs)

    def initial_noise(self, batch: int, generator: torch.Generator | None) -> Tensor:
        if batch < 1:
            raise PolicyError(f"batch must be >= 1, got {batch}")
        shape = (batch, self.horizon, self.action_dim)
        if generator is None:  # the policy's own draw (global RNG), as LeRobot samples
            return self.model.sample_noise(shape, self.device)
        return torch.randn(shape, dtype=torch.float32, device=self.device, generator=generator)

    def denoise(self, x: Tensor, i: int, condition: FlowPrefix) -> Tensor:
        check_chunk(x, self.horizon, self.action_dim)
        if not isinstance(condition, FlowPrefix):
            raise PolicyError(f"condition must be a FlowPrefix, got {type(condition).__name__}")
        b = x.shape[0]
        time = torch.tensor(self.t(i), dtype=torch.float32, device=x.device).expand(b)
        return self._denoise_step(x_t=x, timestep=time, **condition.for_batch(b))

    def step(self, x: Tensor, output: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        if self.eta == 0.0:
            return x + self._dt * output  # LeRobot's Euler update
        # vls.policies.flow's stochastic update, with the noise on the policy's device
        t, t_next = self.t(i), self.t(i + 1)
        x0_hat, eps_hat = x - t * output, x + (1.0 - t) * output
        sigma = self._sigma(t, t_next)
        z = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return ((1.0 - t_next) * x0_hat + math.sqrt(max(0.0, t_next**2 - sigma**2)) * eps_hat
                + sigma * z)

    def renoise(self, x_next: Tensor, i: int, generator: torch.Generator | None) -> Tensor:
        t, t_next = self.t(i), self.t(i + 1)
        c = (1.0 - t) / (1.0 - t_next)
        z = torch.randn(x_next.shape, generator=generator, dtype=x_next.dtype,
                        device=x_next.device)
        return c * x_next + math.sqrt(max(0.0, t**2 - (c * t_next) ** 2)) * z
