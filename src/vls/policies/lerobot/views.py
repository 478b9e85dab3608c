"""The `DenoisingPolicy` view of a LeRobot policy, chosen by what the policy holds."""

from __future__ import annotations

from typing import Any

from vls.policies.base import PolicyError
from vls.policies.lerobot.diffusion import LeRobotDiffusion
from vls.policies.lerobot.flow import LeRobotFlow


def make_view(policy: Any, eta: float = 0.0) -> LeRobotDiffusion | LeRobotFlow:
    """The `DenoisingPolicy` view of a LeRobot DiffusionPolicy, SmolVLA, PI0 or PI05."""
    if hasattr(policy, "diffusion"):
        return LeRobotDiffusion(policy, eta=eta)
    if hasattr(policy, "model") and hasattr(policy.model, "denoise_step"):
        return LeRobotFlow(policy, eta=eta)
    raise PolicyError(f"{type(policy).__name__} is not a supported LeRobot policy "
                      "(DiffusionPolicy, SmolVLA, PI0, PI05)")
