"""Adaptive guidance strength per action chunk (the paper's Eq. adaptive_guidance).

    lambda_t = lambda_max * sigmoid(1 - R_t / R_base)

R_t is the reward of the chunk chosen at chunk t (its final denoising step) under the current
stage's reward, R_base that of the stage's first chunk; rewards are in [0, 1]. As R_t rises
above R_base the strength falls (the frozen policy takes over near completion); as it falls
below, the strength rises towards lambda_max * sigmoid(1) = 0.73 lambda_max. The first chunk of
a stage, before R_base exists, is sampled at lambda_max * sigmoid(0) = lambda_max / 2.

R_base is floored at `base_floor`: a stage whose first chunk scores almost nothing would
otherwise make every later improvement switch guidance off (R_t / R_base huge) while the
reward is still low in absolute terms.
"""

from __future__ import annotations

import math


def adaptive_lambda(reward: float, base: float, lambda_max: float,
                    base_floor: float = 0.05) -> float:
    """lambda_max * sigmoid(1 - reward / max(base, base_floor))."""
    if not (math.isfinite(reward) and math.isfinite(base)):
        raise ValueError(f"rewards must be finite, got R_t={reward!r}, R_base={base!r}")
    z = 1.0 - reward / max(base, base_floor)
    return lambda_max / (1.0 + math.exp(-z))


class AdaptiveStrength:
    """Per-stage state of the schedule: `current` is the lambda for the next chunk."""

    def __init__(self, lambda_max: float, adaptive: bool = True, base_floor: float = 0.05
                 ) -> None:
        if not (math.isfinite(lambda_max) and lambda_max >= 0):
            raise ValueError(f"lambda_max must be a finite number >= 0, got {lambda_max!r}")
        self.lambda_max, self.adaptive, self.base_floor = lambda_max, adaptive, base_floor
        self.base: float | None = None
        self.boost = 1.0  # raised by a stage manager's "retry with stronger guidance"
        self.scale = 1.0  # the stage's own multiple of lambda_max (`new_stage`)
        self.current = 0.5 * lambda_max

    def new_stage(self, scale: float = 1.0) -> None:
        """A new stage, whose ceiling is `scale` * lambda_max."""
        if not (math.isfinite(scale) and scale >= 0):
            raise ValueError(f"a stage's lambda scale must be finite and >= 0, got {scale!r}")
        self.base, self.boost, self.scale = None, 1.0, scale
        self.current = 0.5 * self.lambda_max * scale

    def strengthen(self, factor: float, cap: float) -> None:
        self.boost = min(self.boost * factor, cap)
        self.current = min(self.current * factor, 0.5 * self.lambda_max * self.scale * cap)

    def update(self, reward: float) -> float:
        """Feed the chosen chunk's reward; returns lambda for the next chunk."""
        if self.base is None:
            self.base = reward
        lam_max = self.lambda_max * self.scale * self.boost
        self.current = (adaptive_lambda(reward, self.base, lam_max, self.base_floor)
                        if self.adaptive else 0.5 * lam_max)
        return self.current
