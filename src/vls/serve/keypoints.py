"""Keypoints that arrive with the observations: the controller's `KeypointSource` for a server.

The robot sends its keypoint table in each observation ("keypoints": xyz [K, 3] metres, labels
[K]; protocol.py). The simulated robot sends the simulator's `StateKeypoints` table. A robot that
sends only RGB-D needs grounding (masks -> back-projection -> clustering) on the server:
`ground_keypoints` is where it plugs in.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from vls.rewards.program import Keypoint
from vls.serve.protocol import ProtocolError, Request


def ground_keypoints(request: Request) -> tuple[list[str], np.ndarray]:
    """GROUNDING SEAM: `(labels [K], xyz [K, 3] metres)` from the observation's images.

    Called only when an observation of a steered method has no "keypoints". Grounding from RGB-D
    is not wired into the server yet; until it is, the robot must send them. To wire it: define
    observation fields for the RGB-D views and camera intrinsics / extrinsics, and keep one
    `vls.control.keypoints.GroundedKeypoints` per session (table() at an episode's start,
    positions() per chunk) in place of `MessageKeypoints`."""
    raise ProtocolError("the observation has no 'keypoints' ({'xyz': [K, 3], 'labels': [K]}); "
                        "grounding them from RGB-D in the server is not available yet")


class MessageKeypoints:
    """Positions from the latest observation, in the order of the episode's first table."""

    def __init__(self, labels: list[str], xyz: np.ndarray) -> None:
        self.labels = list(labels)
        self.xyz = np.asarray(xyz, dtype=np.float64)  # [K, 3] metres

    def table(self) -> list[Keypoint]:
        return [Keypoint(i, label, tuple(float(v) for v in p))
                for i, (label, p) in enumerate(zip(self.labels, self.xyz, strict=True))]

    def check(self, labels: list[str] | None, xyz: np.ndarray) -> None:
        """Raise ProtocolError unless an update fits this table (same K, same labels)."""
        if xyz.shape != self.xyz.shape:
            raise ProtocolError(f"keypoints xyz has shape {xyz.shape}, the episode's table "
                                f"{self.xyz.shape}")
        if labels is not None and labels != self.labels:
            raise ProtocolError(f"keypoint labels {labels} differ from the episode's table "
                                f"{self.labels}; send reset=True to start a new episode")

    def update(self, xyz: np.ndarray) -> None:
        self.xyz = np.asarray(xyz, dtype=np.float64)

    def positions(self) -> Tensor:
        return torch.tensor(self.xyz, dtype=torch.float32)  # [K, 3] metres
