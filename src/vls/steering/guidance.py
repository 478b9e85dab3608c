"""Reward-gradient guidance: one denoiser call, the reward of the predicted chunk, its gradient.

The reward is a callable `reward(chunk [B, T, D]) -> [B]`, values in [0, 1] (1 = satisfied), over
chunks in the policy's normalised action units. Where the gradient g is taken:

- `"x0"` (default): g = dR/dx0_hat at x0_hat = x0_hat(x_k) (Tweedie), the denoiser's Jacobian
  dropped (DPS-style without back-propagation): cheap, and free of the 1/sqrt(abar_k) blow-up.
- `"x0"` with `backprop_denoiser`: g = dR(x0_hat(x_k))/dx_k through the network (full chain rule).
- `"noisy"`: g = dR/dx_k at the noisy sample itself (the paper's literal Eq. 3).

The policy then applies g in its own convention (`policy.guide`): eps - lambda sqrt(1 - abar) g
for diffusion, v - lambda g for flow, both ascending R. Before that, g is made safe per particle:
non-finite entries zero that particle's gradient (counted), then its RMS over T x D elements is
clipped to `grad_clip` ("clip"), scaled to 1 ("unit"), or left ("none"); "unit-dim" scales each
action dimension's RMS over the T steps to 1 on its own (a dimension with zero gradient stays
zero), so that a small channel (the gripper) keeps its share beside the path's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from vls.policies.base import DenoisingPolicy
from vls.steering.config import SteeringConfig
from vls.steering.deadline import reward_deadline
from vls.steering.errors import RewardError, SteeringError

Reward = Callable[[Tensor], Tensor]


@dataclass
class Evaluation:
    """One denoiser call at level i and what the steering terms need from it (all detached)."""

    output: Tensor  # eps or v, [B, T, D]
    x0_hat: Tensor  # predicted clean chunk, [B, T, D]
    reward: Tensor  # R(x0_hat), [B]
    grad: Tensor | None  # safe, normalised g, [B, T, D]; None when not asked for
    grad_rms: float  # mean per-particle RMS of the raw gradient (0 when not asked for)
    bad_grads: int  # particles whose gradient was non-finite and was zeroed


def call_reward(reward: Reward, chunk: Tensor, nonfinite: str, where: str,
                timeout_s: float) -> Tensor:
    """reward(chunk) checked: a float tensor of shape [B]; non-finite values raise or become 0.
    The call runs under a deadline of `timeout_s` (`SteeringConfig.reward_timeout_s`, through
    `vls.steering.deadline`): a reward that stops itself there (the reward-program sandbox does)
    or overruns it raises RewardError."""
    batch = chunk.shape[0]
    t0 = time.monotonic()
    try:
        with reward_deadline(timeout_s):
            r = reward(chunk)
    except RewardError:
        raise
    except Exception as e:  # the reward is user or model code: name it, keep the cause
        raise RewardError(f"reward raised {type(e).__name__} {where}: {e}") from e
    if time.monotonic() - t0 > timeout_s:
        raise RewardError(f"reward took {time.monotonic() - t0:.2f} s {where}, past its deadline "
                          f"of {timeout_s:g} s (reward_timeout_s)")
    if not isinstance(r, Tensor):
        raise RewardError(f"reward must return a tensor of shape [{batch}], got {type(r).__name__}")
    if tuple(r.shape) != (batch,):
        raise RewardError(f"reward must return shape [{batch}] (one value per particle), "
                          f"got {tuple(r.shape)} {where}")
    if not r.is_floating_point():
        raise RewardError(f"reward must be a floating-point tensor, got {r.dtype}")
    bad = ~torch.isfinite(r)
    if bad.any():
        if nonfinite == "raise":
            idx = bad.nonzero().flatten().tolist()
            raise RewardError(f"reward is NaN/Inf for particle(s) {idx} {where}")
        r = torch.where(bad, torch.zeros_like(r), r)
    return r


def safe_gradient(g: Tensor, mode: str, clip: float) -> tuple[Tensor, float, int]:
    """Zero non-finite per-particle gradients, then clip / unit-scale each particle's RMS."""
    finite = torch.isfinite(g).flatten(1).all(dim=1)  # [B]
    bad = int((~finite).sum())
    if bad:
        g = torch.where(finite[:, None, None], g, torch.zeros_like(g))
    rms = g.pow(2).flatten(1).mean(dim=1).sqrt()  # [B]
    if mode == "clip":
        g = g * (clip / rms.clamp_min(clip))[:, None, None]
    elif mode == "unit":
        g = g / torch.where(rms > 0, rms, torch.ones_like(rms))[:, None, None]
    elif mode == "unit-dim":  # each action dimension's RMS over T scaled to 1 (where non-zero)
        dim_rms = g.pow(2).mean(dim=1, keepdim=True).sqrt()  # [B, 1, D]
        g = g / torch.where(dim_rms > 0, dim_rms, torch.ones_like(dim_rms))
    return g, float(rms.mean()), bad


def evaluate(policy: DenoisingPolicy, x: Tensor, i: int, condition: Any, reward: Reward,
             config: SteeringConfig, want_grad: bool) -> Evaluation:
    """One denoiser call at level i, the reward of x0_hat, and (if asked) the guidance gradient."""
    where = f"at step {i}"
    if want_grad and config.backprop_denoiser:
        with torch.enable_grad():
            xl = x.detach().requires_grad_(True)
            out = _checked(policy.denoise(xl, i, condition), where)
            x0 = policy.predict_x0(xl, out, i)
            r = call_reward(reward, x0, config.nonfinite, where,
                            config.reward_timeout_s)
            g = _grad(r, xl, where)
        out, x0, r = out.detach(), x0.detach(), r.detach()
    else:
        with torch.no_grad():
            out = _checked(policy.denoise(x, i, condition), where)
            x0 = policy.predict_x0(x, out, i)
        g = None
        if want_grad:
            leaf = (x0 if config.gradient_target == "x0" else x).detach().requires_grad_(True)
            with torch.enable_grad():
                r_leaf = call_reward(reward, leaf, config.nonfinite, where,
                            config.reward_timeout_s)
                g = _grad(r_leaf, leaf, where)
            r = r_leaf.detach() if config.gradient_target == "x0" else None
        else:
            r = None
        if r is None:
            with torch.no_grad():
                r = call_reward(reward, x0, config.nonfinite, where,
                            config.reward_timeout_s)
    if g is None:
        return Evaluation(out, x0, r, None, 0.0, 0)
    g, rms, bad = safe_gradient(g, config.grad_norm, config.grad_clip)
    if config.grip_gain != 1.0:  # the last action dimension: the gripper (every suite here)
        g = torch.cat([g[..., :-1], config.grip_gain * g[..., -1:]], dim=-1)
    return Evaluation(out, x0, r, g, rms, bad)


def _checked(out: Tensor, where: str) -> Tensor:
    if not torch.isfinite(out).all():
        raise SteeringError(f"the denoiser returned NaN/Inf {where}")
    return out


def _grad(r: Tensor, leaf: Tensor, where: str) -> Tensor:
    if not r.requires_grad:
        raise RewardError(f"reward is not differentiable with respect to the chunk {where}: "
                          "it must be computed from the chunk with torch operations")
    (g,) = torch.autograd.grad(r.sum(), leaf, allow_unused=True)
    return torch.zeros_like(leaf) if g is None else g
