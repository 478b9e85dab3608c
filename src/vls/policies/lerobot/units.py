"""From a LeRobot policy's sampled chunk to the actions a reward sees, in real units.

A LeRobot policy samples `x [B, T, D_model]` in normalised units; what the robot receives is
`unnormalise(x[:, first:, :D])`:

- `first`: DiffusionPolicy's chunk starts `n_obs_steps - 1` steps in the past (its
  `generate_actions` keeps `[n_obs_steps - 1 : ...]`); the flow policies' chunk starts now (0).
- `D`: the flow policies pad actions to `max_action_dim`; the real dimension is the config's
  action feature (the policy itself cuts the padding in `_get_action_chunk`).
- `unnormalise`: the `UnnormalizerProcessorStep` of the policy's postprocessor (lerobot >= 0.4
  keeps normalisation in the processor pipelines, not in the policy), applied as a differentiable
  torch function so that reward gradients flow back to x.

So the reward receives `[B, T - first, D]` in the units of the dataset the policy was trained on,
the first step being the action executed now.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torch import Tensor

from vls.policies.base import PolicyError

Unnormalise = Callable[[Tensor], Tensor]


def find_unnormaliser(postprocessor: Any) -> Unnormalise:
    """The action unnormaliser of a LeRobot postprocessor pipeline (identity when it has none)."""
    from lerobot.processor.normalize_processor import UnnormalizerProcessorStep

    steps = getattr(postprocessor, "steps", None)
    if steps is None:
        raise PolicyError("postprocessor must be a LeRobot processor pipeline (with .steps), "
                          f"got {type(postprocessor).__name__}")
    found = [s for s in steps if isinstance(s, UnnormalizerProcessorStep)]
    if len(found) > 1:
        raise PolicyError("the postprocessor has more than one UnnormalizerProcessorStep")
    if not found:
        return _identity
    step = found[0]
    return lambda x: step._normalize_action(x, inverse=True)


def _identity(x: Tensor) -> Tensor:
    return x


class ActionUnits:
    """`to_real(x [B, T, D_model]) -> [B, T - first, D]`, differentiable."""

    def __init__(self, first_step: int, action_dim: int, unnormalise: Unnormalise | None) -> None:
        if first_step < 0 or action_dim < 1:
            raise PolicyError(f"bad action slice: first_step={first_step}, dim={action_dim}")
        self.first_step = first_step
        self.action_dim = action_dim
        self.unnormalise = unnormalise or _identity

    def to_real(self, x: Tensor) -> Tensor:
        return self.unnormalise(x[:, self.first_step:, : self.action_dim])

    def reward(self, reward: Callable[[Tensor], Tensor]) -> Callable[[Tensor], Tensor]:
        """`reward` (over real actions) as a reward over the policy's own chunks."""

        def on_model_chunk(x: Tensor) -> Tensor:
            return reward(self.to_real(x))

        return on_model_chunk
