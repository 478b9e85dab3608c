"""`SteeringConfig`: every option of the guided sampler, validated, and its named presets.

Scales and windows: a window `(start, end)` is a range of denoising progress i / N in [0, 1]
(0 = the first, noisiest step), half-open, so `(0.0, 1.0)` covers every step and `(0.0, 0.3)` the
first 30 %. Gradients are measured per particle as the RMS over the chunk's T x D elements.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

GradientTarget = Literal["x0", "noisy"]
GradNorm = Literal["clip", "unit", "unit-dim", "none"]
Potential = Literal["current", "max", "diff", "sum"]
Resampler = Literal["multinomial", "systematic"]
Selection = Literal["best", "sample"]
NonFinite = Literal["raise", "penalize"]

_CHOICES: dict[str, tuple[str, ...]] = {
    "gradient_target": ("x0", "noisy"),
    "grad_norm": ("clip", "unit", "unit-dim", "none"),
    "fk_potential": ("current", "max", "diff", "sum"),
    "fk_resampler": ("multinomial", "systematic"),
    "selection": ("best", "sample"),
    "nonfinite": ("raise", "penalize"),
}


class ConfigError(ValueError):
    """An unknown key or an out-of-range value in a steering configuration."""


@dataclass(frozen=True)
class SteeringConfig:
    """Options of `steer()`. Defaults are the paper's `vls` setting (see `PRESETS`)."""

    particles: int = 10  # B; the paper's K = 10
    # Reward-gradient guidance: eps_hat = eps - lambda sqrt(1 - abar) g  /  v_hat = v - lambda g
    guidance_scale: float = 1.0  # lambda (the controller replaces it by lambda_t per chunk)
    guidance_window: tuple[float, float] = (0.0, 1.0)
    gradient_target: GradientTarget = "x0"  # g = dR/dx0_hat ("x0") or dR/dx_k ("noisy")
    backprop_denoiser: bool = False  # with "x0": g = dR(x0_hat(x_k))/dx_k through the network
    grad_norm: GradNorm = "unit"  # per-particle RMS: scaled to 1, clipped to grad_clip, or left
    grad_clip: float = 1.0
    # the gripper's share: the last action dimension's normalised gradient times this (1: as
    # the others). A gripper command is one channel of D; beside the path's it may be too weak
    # to hold a close against a policy whose prior opens there
    grip_gain: float = 1.0
    # Inner MCMC (ITPS stochastic sampling): M updates per level; None = 4 diffusion / 1 flow.
    mcmc_steps: int | None = None
    # Repulsion: descend U = sum_{i != j} 1 / (d_ij + eps), d_ij the RMS distance of particles.
    repulsion_scale: float = 0.5
    repulsion_window: tuple[float, float] = (0.0, 0.3)
    repulsion_eps: float = 1e-2
    # Feynman-Kac resampling with potentials G = exp(fk_lambda * potential).
    fk: bool = True
    fk_potential: Potential = "current"  # the paper's G = exp(R); "diff" targets p * exp(lam R)
    fk_lambda: float = 1.0
    fk_interval: int = 1  # resample every n steps (0 = only when ESS is low)
    fk_ess_threshold: float = 0.0  # also resample when ESS < threshold * B
    fk_resampler: Resampler = "multinomial"
    selection: Selection = "best"  # final chunk: highest reward, or drawn by the final weights
    nonfinite: NonFinite = "raise"  # non-finite reward: error, or count it as reward 0, no gradient
    reward_timeout_s: float = 2.0  # deadline of one reward call (vls.steering.deadline)

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ConfigError(msg)

        for key, choices in _CHOICES.items():
            need(getattr(self, key) in choices,
                 f"{key} must be one of {choices}, got {getattr(self, key)!r}")
        need(_integer(self.particles) and self.particles >= 1,
             f"particles must be an integer >= 1, got {self.particles!r}")
        for key in ("guidance_scale", "repulsion_scale", "fk_lambda"):
            need(_finite_number(getattr(self, key)) and getattr(self, key) >= 0,
                 f"{key} must be a finite number >= 0, got {getattr(self, key)!r}")
        need(_finite_number(self.grad_clip) and self.grad_clip > 0, "grad_clip must be > 0")
        need(_finite_number(self.grip_gain) and self.grip_gain >= 0, "grip_gain must be >= 0")
        need(_finite_number(self.reward_timeout_s) and self.reward_timeout_s > 0,
             f"reward_timeout_s must be a number of seconds > 0, got {self.reward_timeout_s!r}")
        need(_finite_number(self.repulsion_eps) and self.repulsion_eps > 0,
             "repulsion_eps must be > 0")
        for key in ("guidance_window", "repulsion_window"):
            w = getattr(self, key)
            need(isinstance(w, tuple) and len(w) == 2 and all(_finite_number(v) for v in w)
                 and 0.0 <= w[0] <= w[1] <= 1.0,
                 f"{key} must be (start, end) with 0 <= start <= end <= 1, got {w!r}")
        need(self.mcmc_steps is None or (_integer(self.mcmc_steps) and self.mcmc_steps >= 1),
             f"mcmc_steps must be None or an integer >= 1, got {self.mcmc_steps!r}")
        need(_integer(self.fk_interval) and self.fk_interval >= 0,
             f"fk_interval must be an integer >= 0, got {self.fk_interval!r}")
        need(_finite_number(self.fk_ess_threshold) and 0.0 <= self.fk_ess_threshold <= 1.0,
             "fk_ess_threshold must be in [0, 1]")
        need(not (self.fk and self.fk_interval == 0 and self.fk_ess_threshold == 0.0),
             "fk is on but never resamples: set fk_interval >= 1 or fk_ess_threshold > 0")
        need(not (self.backprop_denoiser and self.gradient_target == "noisy"),
             "backprop_denoiser applies to gradient_target='x0' only")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SteeringConfig:
        """Build from a mapping (a user's JSON/TOML); unknown keys are an error, lists -> tuples."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a steering config must be a mapping, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown steering option(s) {unknown}; known: {sorted(known)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> SteeringConfig:
        """A validated copy with some options changed (unknown keys are an error)."""
        return SteeringConfig.from_dict({**self.to_dict(), **changes})

    def mcmc_for(self, time_convention: str) -> int:
        """Inner MCMC updates per level: as set, else 4 for diffusion and 1 for flow (Alg. 1)."""
        if self.mcmc_steps is not None:
            return self.mcmc_steps
        return 4 if time_convention.startswith("diffusion") else 1


def _integer(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _finite_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and abs(v) < float("inf")


_VLS = SteeringConfig()

# Named presets. `vls` is the paper's method (Alg. 1: K = 10, MCMC 4 / 1, RBF early, FK with
# exp(R) every step); the ablations remove exactly one component; `base` is the frozen policy.
PRESETS: dict[str, SteeringConfig] = {
    "vls": _VLS,
    "no-grad": _VLS.replace(guidance_scale=0.0),
    "no-fk": _VLS.replace(fk=False),
    "no-rbf": _VLS.replace(repulsion_scale=0.0),
    "base": SteeringConfig(particles=1, guidance_scale=0.0, mcmc_steps=1, repulsion_scale=0.0,
                           fk=False),
}


def preset(name: str, **overrides: Any) -> SteeringConfig:
    """A named preset, optionally with validated overrides: `preset("vls", particles=16)`."""
    if name not in PRESETS:
        raise ConfigError(f"unknown steering preset {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]
