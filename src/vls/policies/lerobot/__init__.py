"""Steer LeRobot policies in place: DiffusionPolicy (DDPM / DDIM), SmolVLA, PI0, PI05.

Supported lerobot versions: >= 0.7.1, < 0.8, checked when this package is imported (an
unsupported or missing lerobot raises `LeRobotUnavailable`, an ImportError). Run in CI: 0.7.1 on
Python 3.12 with its own torch 2.14 / transformers 5.22: DiffusionPolicy, SmolVLA, PI0 and PI05.

    from vls.steering.lerobot import attach
    steering = attach(policy, reward, preset("vls", particles=8), postprocessor=post)
    action = post(policy.select_action(pre(observation)))
    steering.detach()

- `vls.steering.lerobot.attach` / `LeRobotSteering`: the in-place hook (there: it steers).
- `LeRobotDiffusion`, `LeRobotFlow`, `make_view`: the policies as `DenoisingPolicy` objects, for
  `vls.steering.steer` directly.
- `ActionUnits`, `find_unnormaliser`: the reward's view of a chunk, in real units.
"""

from vls.policies.lerobot._compat import (
    SUPPORTED,
    TESTED,
    LeRobotUnavailable,
    check_version,
    import_lerobot,
)

__version_lerobot__ = import_lerobot()

from vls.policies.lerobot.diffusion import LeRobotDiffusion
from vls.policies.lerobot.flow import FlowPrefix, LeRobotFlow
from vls.policies.lerobot.units import ActionUnits, find_unnormaliser
from vls.policies.lerobot.views import make_view

__all__ = [
    "SUPPORTED",
    "TESTED",
    "ActionUnits",
    "FlowPrefix",
    "LeRobotDiffusion",
    "LeRobotFlow",
    "LeRobotUnavailable",
    "check_version",
    "find_unnormaliser",
    "make_view",
]
