"""Frozen policies exposed one denoising step at a time (the `DenoisingPolicy` protocol)."""

from vls.policies.base import DenoiserNetwork, DenoisingPolicy, PolicyError, TimeConvention
from vls.policies.diffusion import DiffusionPolicy, make_scheduler
from vls.policies.flow import FlowMatchingPolicy

__all__ = [
    "DenoiserNetwork",
    "DenoisingPolicy",
    "DiffusionPolicy",
    "FlowMatchingPolicy",
    "PolicyError",
    "TimeConvention",
    "make_scheduler",
]
