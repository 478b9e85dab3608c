"""`TrainConfig`: everything that defines a base policy and its training run, and named presets.

The same config travels with the checkpoint, so a loaded policy samples exactly as trained.
Shapes: observation history `n_obs` x state `obs_dim` (flattened into the FiLM condition), action
chunks `[horizon, action_dim]`, of which the controller executes the first `n_action_steps`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

POLICY_KINDS = ("diffusion", "flow")


class TrainConfigError(ValueError):
    pass


@dataclass(frozen=True)
class TrainConfig:
    policy: str = "diffusion"  # "diffusion" (epsilon, DDPM training) | "flow" (pi0 convention)
    horizon: int = 16
    n_obs: int = 2
    n_action_steps: int = 8
    obs_dim: int = 0  # filled from the data
    action_dim: int = 0  # filled from the data
    channels: tuple[int, ...] = (64, 128)
    emb_dim: int = 64
    kernel: int = 5
    obs_hidden: tuple[int, ...] = ()  # MLP widths on the observation before FiLM; () = none
    # language conditioning: a sentence encoder's name or folder (vls.policies.language), whose
    # embedding of the episode's instruction, `language_dim` wide, follows the state history in
    # the condition; "" = none (the policy never reads the instruction)
    language: str = ""
    language_dim: int = 0  # filled from the encoder
    num_train_timesteps: int = 100  # diffusion
    sampler: str = "ddim"  # diffusion sampling: "ddim" | "ddpm"
    num_steps: int = 10  # denoising steps when sampling
    eta: float = 0.0  # DDIM eta / flow noise injection at sampling
    # diffusion: diffusers' timestep spacing; "trailing" starts every step count at the top
    # noise level (vls.policies.diffusion); recorded in checkpoints
    timestep_spacing: str = "trailing"
    batch_size: int = 256
    steps: int = 5000
    lr: float = 1e-3
    weight_decay: float = 1e-6
    val_fraction: float = 0.1
    val_every: int = 500
    save_every: int = 1000
    seed: int = 0
    obs_std_floor: float = 0.01  # state units (metres): constant dims do not explode
    # EMA of the weights (the saved, sampled network), as in Diffusion Policy: decay
    # 1 - (1 + step)^-ema_power, capped at ema_max_decay; ema_power 0 switches it off.
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise TrainConfigError(msg)

        need(self.policy in POLICY_KINDS, f"policy must be one of {POLICY_KINDS}")
        need(self.sampler in ("ddim", "ddpm"), "sampler must be ddim or ddpm")
        need(self.timestep_spacing in ("trailing", "leading", "linspace"),
             "timestep_spacing must be trailing, leading or linspace")
        for k in ("horizon", "n_obs", "n_action_steps", "batch_size", "steps", "num_steps",
                  "num_train_timesteps", "val_every", "save_every", "emb_dim", "kernel"):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                 f"{k} must be an integer >= 1, got {v!r}")
        need(self.n_action_steps <= self.horizon, "n_action_steps must be <= horizon")
        need(self.num_steps <= self.num_train_timesteps or self.policy == "flow",
             "num_steps must be <= num_train_timesteps")
        need(0.0 <= self.eta <= 1.0, "eta must be in [0, 1]")
        need(0.0 <= self.val_fraction < 0.5, "val_fraction must be in [0, 0.5)")
        need(self.lr > 0 and self.obs_std_floor > 0, "lr and obs_std_floor must be > 0")
        need(self.ema_power >= 0 and 0 <= self.ema_max_decay < 1,
             "ema_power must be >= 0 and ema_max_decay in [0, 1)")
        need(len(self.channels) >= 1 and all(c % 8 == 0 for c in self.channels),
             "channels must be multiples of 8 (GroupNorm)")
        need(all(isinstance(h, int) and h >= 1 for h in self.obs_hidden),
             "obs_hidden must be positive integers")
        need(isinstance(self.language, str), "language must be an encoder name or folder")
        need(isinstance(self.language_dim, int) and self.language_dim >= 0
             and (self.language_dim == 0 or self.language),
             "language_dim must be >= 0, and 0 without an encoder")

    @property
    def cond_dim(self) -> int:
        """Width of the condition: the flattened state history, then the instruction."""
        return self.n_obs * self.obs_dim + self.language_dim

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise TrainConfigError(f"unknown training option(s) {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> TrainConfig:
        return TrainConfig.from_dict({**self.to_dict(), **changes})


PRESETS: dict[str, TrainConfig] = {
    # per-task Meta-World policies and the tabletop play policy (0.5 M parameters)
    "small": TrainConfig(),
    # CI and tests: a few hundred steps on a tiny dataset
    "tiny": TrainConfig(channels=(16, 32), emb_dim=16, batch_size=32, steps=200, val_every=50,
                        save_every=100, num_steps=5, num_train_timesteps=50),
}


def preset(name: str, **overrides: Any) -> TrainConfig:
    if name not in PRESETS:
        raise TrainConfigError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]
