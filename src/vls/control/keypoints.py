"""Keypoint sources for the controller: a table at the start of an episode, positions per chunk.

`StateKeypoints` reads the simulator state (`env.scene_points()`: label -> xyz metres) and tracks
each keypoint by its label, so rewards follow objects that move. Grounded keypoints (RGB-D) plug
in behind the same two methods.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from vls.rewards.program import Keypoint


class KeypointSource(Protocol):
    def table(self) -> list[Keypoint]: ...  # ids 0..K-1, at the episode's start

    def positions(self) -> Tensor: ...  # [K, 3] metres, now, in the table's order


class StateKeypoints:
    def __init__(self, env: Any) -> None:
        if not hasattr(env, "scene_points"):
            raise TypeError(f"{type(env).__name__} has no scene_points(): cannot read keypoints "
                            "from its state")
        self.env = env
        self.labels: list[str] = []

    def table(self) -> list[Keypoint]:
        points = self.env.scene_points()
        self.labels = [label for label, _ in points]
        if len(set(self.labels)) != len(self.labels):
            raise ValueError(f"scene point labels must be unique, got {self.labels}")
        return [Keypoint(i, label, tuple(float(v) for v in xyz))
                for i, (label, xyz) in enumerate(points)]

    def positions(self) -> Tensor:
        now = dict(self.env.scene_points())
        missing = [label for label in self.labels if label not in now]
        if missing:
            raise ValueError(f"keypoints {missing} are no longer in the scene")
        return torch.tensor(np.stack([now[label] for label in self.labels]), dtype=torch.float32)
