"""Trajectory decoding: an action chunk in the policy's normalised units -> an end-effector path.

Conventions, fixed here for every reward program:
  chunk      `[B, T, D]`, the policy's normalised action units
  positions  `[B, T + 1, 3]` metres, world frame; index 0 is the *current* end-effector position,
             index t the position commanded after t actions
  gripper    `[B, T]` the gripper command of each action in the embodiment's units
             (Meta-World: -1 open, +1 closed)
World frame of the simulated benchmarks (Meta-World's): x to the robot's right, y away from the
robot, z up.

Every decoder is differentiable in the chunk (bounds are hard clamps: zero gradient outside).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor


class DecodingError(ValueError):
    """A chunk or state that does not fit the action space."""


@dataclass(frozen=True)
class Trajectory:
    positions: Tensor  # [B, T + 1, 3] metres; positions[:, 0] = current position
    gripper: Tensor  # [B, T] command per action


@dataclass(frozen=True)
class Normalizer:
    """Affine map from normalised to environment units: a_env = a_norm * scale + offset, per dim."""

    scale: tuple[float, ...]
    offset: tuple[float, ...]

    @classmethod
    def identity(cls, dim: int) -> Normalizer:
        return cls((1.0,) * dim, (0.0,) * dim)

    @classmethod
    def from_min_max(cls, low: Sequence[float], high: Sequence[float]) -> Normalizer:
        """The inverse of min-max normalisation to [-1, 1] (diffusion policy's convention)."""
        return cls(tuple((h - lo) / 2 for lo, h in zip(low, high, strict=True)),
                   tuple((h + lo) / 2 for lo, h in zip(low, high, strict=True)))

    @classmethod
    def from_mean_std(cls, mean: Sequence[float], std: Sequence[float]) -> Normalizer:
        return cls(tuple(std), tuple(mean))

    def unnormalize(self, a: Tensor) -> Tensor:
        if a.shape[-1] != len(self.scale):
            raise DecodingError(f"action dim {a.shape[-1]} != normaliser dim {len(self.scale)}")
        scale = torch.tensor(self.scale, dtype=a.dtype)
        return a * scale + torch.tensor(self.offset, dtype=a.dtype)


def _inputs(chunk: Tensor, dim: int, position: Tensor, normalizer: Normalizer | None
            ) -> tuple[Tensor, Tensor]:
    """Checked `(start [B, 3], actions [B, T, dim] in env units)`."""
    if chunk.dim() != 3 or chunk.shape[-1] != dim:
        raise DecodingError(f"chunk must be [B, T, {dim}], got {tuple(chunk.shape)}")
    start = torch.as_tensor(position, dtype=chunk.dtype)
    if start.shape == (3,):
        start = start.expand(chunk.shape[0], 3)
    if start.shape != (chunk.shape[0], 3):
        raise DecodingError(f"current position must be [3] or [B, 3], got {tuple(start.shape)}")
    return start, normalizer.unnormalize(chunk) if normalizer else chunk


@dataclass(frozen=True)
class DeltaEEF:
    """Delta end-effector position plus gripper, as Meta-World's mocap arm.

    Each action a (env units, clipped to [-1, 1] like the env does) moves the commanded position by
    `gain * step_m * a[:3]`, then the position is clamped to the workspace `bounds`. `gain` models
    the hand's lag behind its mocap target (about 0.55-1.0 in Meta-World: fit it with `fit_gain`).
    """

    step_m: float = 0.01
    gain: float = 1.0
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    gripper_index: int = 3
    action_dim: int = 4
    normalizer: Normalizer | None = None

    def decode(self, chunk: Tensor, position: Tensor) -> Trajectory:
        start, a = _inputs(chunk, self.action_dim, position, self.normalizer)
        a = a.clamp(-1.0, 1.0)
        steps = self.gain * self.step_m * a[..., :3]  # [B, T, 3] metres
        if self.bounds is None:
            pos = start[:, None] + torch.cumsum(steps, dim=1)
        else:  # the env clamps after every step, so clamp sequentially
            lo = torch.tensor(self.bounds[0], dtype=a.dtype)
            hi = torch.tensor(self.bounds[1], dtype=a.dtype)
            p, out = start, []
            for t in range(steps.shape[1]):
                p = torch.clamp(p + steps[:, t], lo, hi)
                out.append(p)
            pos = torch.stack(out, dim=1)
        return Trajectory(torch.cat([start[:, None], pos], dim=1), a[..., self.gripper_index])


def fit_gain(actions: Tensor, positions: Tensor, step_m: float = 0.01) -> float:
    """Least-squares gain g in  p[t+1] - p[t] = g * step_m * a[t, :3]  from logged episodes.

    actions `[N, T, >=3]` (env units), positions `[N, T + 1, 3]` metres (observed hand positions).
    """
    cmd = step_m * actions[..., :3].clamp(-1, 1).reshape(-1)
    moved = (positions[:, 1:] - positions[:, :-1]).reshape(-1)
    denom = float((cmd * cmd).sum())
    if denom == 0.0:
        raise DecodingError("actions never move the hand: cannot fit a gain")
    return float((cmd * moved).sum()) / denom


@dataclass(frozen=True)
class AbsoluteEEF:
    """Absolute end-effector targets: a[:3] is the commanded position in metres."""

    gripper_index: int = 3
    action_dim: int = 4
    normalizer: Normalizer | None = None

    def decode(self, chunk: Tensor, position: Tensor) -> Trajectory:
        start, a = _inputs(chunk, self.action_dim, position, self.normalizer)
        positions = torch.cat([start[:, None], a[..., :3]], dim=1)
        return Trajectory(positions, a[..., self.gripper_index])


@dataclass(frozen=True)
class JointSpace:
    """Joint-position actions through the embodiment's differentiable forward kinematics.

    `fk(q [..., J]) -> [..., 3]` end-effector position in metres; `gripper_index` indexes the
    action (None: no gripper, zeros returned). `position` for decode is the current [B, 3]
    end-effector position (e.g. fk of the current joints).
    """

    fk: Callable[[Tensor], Tensor]
    joints: int
    gripper_index: int | None = None
    normalizer: Normalizer | None = None

    @property
    def action_dim(self) -> int:
        return self.joints + (self.gripper_index is not None)

    def decode(self, chunk: Tensor, position: Tensor) -> Trajectory:
        start, a = _inputs(chunk, self.action_dim, position, self.normalizer)
        q = a[..., : self.joints]
        pos = self.fk(q)
        if pos.shape != (*q.shape[:-1], 3):
            raise DecodingError(f"fk must return [B, T, 3], got {tuple(pos.shape)}")
        grip = a[..., self.gripper_index] if self.gripper_index is not None else torch.zeros_like(
            q[..., 0])
        return Trajectory(torch.cat([start[:, None], pos], dim=1), grip)


ActionSpace = DeltaEEF | AbsoluteEEF | JointSpace
