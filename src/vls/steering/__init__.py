"""The guided sampler: reward gradients, repulsion, inner MCMC and FK resampling.

Depends on the `DenoisingPolicy` protocol and a reward callable only.
"""

from vls.steering.config import PRESETS, ConfigError, SteeringConfig, preset
from vls.steering.errors import RewardError, SteeringError
from vls.steering.sampler import SteeringResult, StepTrace, steer

__all__ = [
    "PRESETS",
    "ConfigError",
    "RewardError",
    "SteeringConfig",
    "SteeringError",
    "SteeringResult",
    "StepTrace",
    "preset",
    "steer",
]
