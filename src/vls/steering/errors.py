"""Errors of the steering engine: each says which step and which particles went wrong."""


class SteeringError(ValueError):
    """The sampler cannot run as asked (bad input shapes, a deterministic sampler with FK, ...)."""


class RewardError(SteeringError):
    """The reward callable returned something unusable: wrong type or shape, NaN / Inf, no grad."""
