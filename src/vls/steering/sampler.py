"""`steer()`: the guided sampler of VLS (the paper's Algorithm 1, denoising loop).

Per chunk, B particles start from noise; at each level i of the policy's N steps:

  update(x_i):                                    one guided step to level i + 1
      out   = denoiser(x_i)                       one call for the whole batch
      g     = grad R at x0_hat (or x_i)           guidance.evaluate
      out   = guide(out, g, lambda)               eps - lambda sqrt(1-abar) g  |  v - lambda g
      out   = guide(out, g_rep, lambda_rep)       repulsion, early window only
      x'    = step(x_i, out)                      the policy's own scheduler / Euler update
  x_i = refine_level(x_i)                         M - 1 cycles of update + renoise (inner MCMC,
                                                  only where guidance is on)
  FK: log w += lam_fk * phi(R(x0_hat(x_i))); resample x_i on schedule / low ESS
  x_{i+1} = update(x_i)                           the M-th update, reusing FK's denoiser call

then the final rewards R(x_N), a last FK update, and the selection of one chunk. With guidance,
repulsion, MCMC and FK all off the loop makes exactly the calls of `policy.sample` in the same
order, so B = 1 reproduces the unsteered sampler bit for bit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from vls.policies.base import DenoisingPolicy
from vls.steering.config import SteeringConfig
from vls.steering.errors import SteeringError
from vls.steering.fk import FKState, effective_sample_size, normalized_weights, resample_indices
from vls.steering.guidance import Evaluation, Reward, call_reward, evaluate
from vls.steering.mcmc import refine_level
from vls.steering.repulsion import mean_pairwise_distance, repulsion_gradient


@dataclass(frozen=True)
class StepTrace:
    """What happened at one denoising level (after its last inner update)."""

    step: int
    reward_mean: float
    reward_min: float
    reward_max: float
    ess: float  # before any resampling at this level; B when FK is off
    resampled: bool
    spread: float  # mean pairwise RMS distance of x at this level
    guided: bool
    repelled: bool
    mcmc: int  # denoiser calls made at this level
    grad_rms: float  # mean raw reward-gradient RMS (0 when not guided)
    bad_grads: int  # particles whose gradient was non-finite and zeroed


@dataclass
class SteeringResult:
    """The chosen chunk `[T, D]`, all final particles `[B, T, D]`, their rewards and weights."""

    chunk: Tensor
    particles: Tensor
    rewards: Tensor  # R(particles), [B]
    log_weights: Tensor  # final normalised log-weights [B] (log(1/B) each when FK is off)
    index: int  # which particle is `chunk`
    denoiser_calls: int
    seconds: float
    trace: list[StepTrace] = field(default_factory=list)

    def trace_dict(self) -> dict[str, list]:
        """Column-wise trace, for plots and JSON."""
        if not self.trace:
            return {}
        return {k: [getattr(s, k) for s in self.trace] for k in StepTrace.__dataclass_fields__}


def in_window(progress: float, window: tuple[float, float]) -> bool:
    start, end = window
    return start <= progress < end or (end >= 1.0 and progress >= start)


def steer(policy: DenoisingPolicy, condition: Any, reward: Reward, config: SteeringConfig,
          generator: torch.Generator | None = None, *,
          guidance_scale: float | None = None) -> SteeringResult:
    """Sample one chunk from `policy` steered towards high `reward`.

    `condition` is `policy.encode(observation)`, computed once and shared by every particle.
    `reward(chunk [B, T, D]) -> [B]` in [0, 1]. `guidance_scale` overrides `config.guidance_scale`
    (the controller's per-chunk lambda_t).
    """
    if not isinstance(policy, DenoisingPolicy):
        raise SteeringError(f"{type(policy).__name__} does not implement the DenoisingPolicy "
                            "protocol (vls.policies.base)")
    if not isinstance(config, SteeringConfig):
        raise SteeringError(f"config must be a SteeringConfig, got {type(config).__name__}")
    lam = config.guidance_scale if guidance_scale is None else guidance_scale
    if not isinstance(lam, int | float) or not 0.0 <= lam < float("inf"):
        raise SteeringError(f"guidance_scale must be a finite number >= 0, got {lam!r}")
    b, n = config.particles, policy.num_steps
    mcmc = config.mcmc_for(policy.time_convention)
    guided_levels = [lam > 0 and in_window(i / n, config.guidance_window) for i in range(n)]
    use_fk = config.fk and b > 1
    if use_fk and not policy.stochastic and not (mcmc > 1 and any(guided_levels)):
        raise SteeringError(
            "FK resampling needs a stochastic sampler: with a deterministic one (DDIM eta = 0, "
            "flow eta = 0) the resampled copies stay identical. Use DDPM, DDIM eta > 0, flow "
            "eta > 0, or inner MCMC (mcmc_steps > 1), or set fk=False.")

    t0 = time.perf_counter()
    x = policy.initial_noise(b, generator)
    fk = FKState.start(b)
    trace: list[StepTrace] = []
    calls = 0
    for i in range(n):
        guided = guided_levels[i]
        repel = config.repulsion_scale > 0 and b > 1 and in_window(i / n, config.repulsion_window)
        inner = mcmc if guided else 1

        def guided_step(x: Tensor, ev: Evaluation, i: int = i, guided: bool = guided,
                        repel: bool = repel) -> Tensor:
            """One guided update from level i to i + 1, given x's denoiser evaluation."""
            out = ev.output
            if guided:  # eps - lambda sqrt(1 - abar) g  |  v - lambda g
                out = policy.guide(x, out, ev.grad, lam, i)
            if repel:  # the same equation with the repulsion direction, early steps only
                out = policy.guide(x, out, repulsion_gradient(x, config.repulsion_eps),
                                   config.repulsion_scale, i)
            with torch.no_grad():
                return policy.step(x, out, i, generator)

        def evaluate_at(x: Tensor, i: int = i, guided: bool = guided) -> Evaluation:
            return evaluate(policy, x, i, condition, reward, config, want_grad=guided)

        x = refine_level(policy, x, i, inner, lambda v: guided_step(v, evaluate_at(v)), generator)
        ev = evaluate_at(x)  # the last update's denoiser call, shared with FK
        calls += inner
        ess, resampled = float(b), False
        if use_fk:
            fk.update(ev.reward, config.fk_potential, config.fk_lambda)
            ess = effective_sample_size(fk.log_w)
            due = config.fk_interval > 0 and (i + 1) % config.fk_interval == 0
            if due or ess < config.fk_ess_threshold * b:
                idx = resample_indices(fk.log_w, config.fk_resampler, generator)
                fk.reindex(idx)
                x, ev = x[idx], _reindex(ev, idx)
                resampled = True
        x_next = guided_step(x, ev)
        trace.append(StepTrace(
            step=i, reward_mean=float(ev.reward.mean()), reward_min=float(ev.reward.min()),
            reward_max=float(ev.reward.max()), ess=ess, resampled=resampled,
            spread=mean_pairwise_distance(x), guided=guided, repelled=repel, mcmc=inner,
            grad_rms=ev.grad_rms, bad_grads=ev.bad_grads))
        x = x_next

    if not torch.isfinite(x).all():
        raise SteeringError("the sampler produced a non-finite chunk")
    with torch.no_grad():
        r = call_reward(reward, x, config.nonfinite, "on the final chunk",
                        config.reward_timeout_s)
    if use_fk:
        fk.update(r, config.fk_potential, config.fk_lambda)
    log_w = torch.log(normalized_weights(fk.log_w))
    index = _select(config.selection, r, log_w, use_fk, generator)
    return SteeringResult(chunk=x[index], particles=x, rewards=r, log_weights=log_w, index=index,
                          denoiser_calls=calls, seconds=time.perf_counter() - t0, trace=trace)


def _reindex(ev: Evaluation, idx: Tensor) -> Evaluation:
    ev.output, ev.x0_hat, ev.reward = ev.output[idx], ev.x0_hat[idx], ev.reward[idx]
    if ev.grad is not None:
        ev.grad = ev.grad[idx]
    return ev


def _select(selection: str, r: Tensor, log_w: Tensor, use_fk: bool,
            generator: torch.Generator | None) -> int:
    """'best': the highest final reward (first on ties). 'sample': a draw from the final FK
    weights, or uniform when FK is off (each particle is then a draw of the guided sampler)."""
    if selection == "best" or r.shape[0] == 1:
        return int(torch.argmax(r))
    w = normalized_weights(log_w) if use_fk else torch.full_like(r, 1.0 / r.shape[0]).double()
    return int(torch.multinomial(w, 1, generator=generator))
