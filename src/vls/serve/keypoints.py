"""Keypoints that arrive with the observations: the controller's `KeypointSource` for a server.

The robot sends its keypoint table in each observation ("keypoints": xyz [K, 3] metres, labels
[K]; protocol.py) — the simulated robot sends the simulator's `StateKeypoints` table — or its
calibrated RGB-D views ("grounding"), which the server grounds (`ServerGrounding`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from vls.grounding.camera import GroundingError, RGBDFrame
from vls.rewards.program import Keypoint
from vls.serve.protocol import ProtocolError

MAX_VIEWS = 8


def grounding_field(raw: dict) -> tuple[list[RGBDFrame], dict[int, str], list[str]]:
    """Validate the observation's "grounding" field -> (frames, segmentation id -> label,
    objects in table order), or ProtocolError."""
    g = raw.get("grounding")
    if not isinstance(g, dict) or not {"views", "labels", "objects"} <= set(g):
        raise ProtocolError("the observation has neither 'keypoints' ({'xyz': [K, 3], 'labels': "
                            "[K]}) nor 'grounding' ({'views': [...], 'labels': {id: label}, "
                            "'objects': [label, ...]})")
    views, labels, objects = g["views"], g["labels"], g["objects"]
    if not (isinstance(views, list) and 0 < len(views) <= MAX_VIEWS):
        raise ProtocolError(f"grounding views must be a list of 1-{MAX_VIEWS} views")
    if not (isinstance(labels, dict) and isinstance(objects, list) and objects
            and all(isinstance(o, str) for o in objects)):
        raise ProtocolError("grounding labels must be {segmentation id: label} and objects a "
                            "non-empty list of labels")
    try:
        id_labels = {int(k): str(v) for k, v in labels.items()}
    except (TypeError, ValueError):
        raise ProtocolError("grounding labels keys must be integer segmentation ids") from None
    frames = []
    for i, v in enumerate(views):
        if not isinstance(v, dict):
            raise ProtocolError(f"grounding view {i} must be a dict")
        missing = {"rgb", "depth", "intrinsics", "cam_to_world", "segmentation"} - set(v)
        if missing:
            raise ProtocolError(f"grounding view {i} lacks {sorted(missing)}")
        seg = v["segmentation"]
        if not (isinstance(seg, np.ndarray) and seg.dtype.kind in "iu"):
            raise ProtocolError(f"grounding view {i}: segmentation must be an int array")
        try:
            frames.append(RGBDFrame(v["rgb"], v["depth"], np.asarray(v["intrinsics"], float),
                                    np.asarray(v["cam_to_world"], float), seg,
                                    str(v.get("name", f"view{i}"))))
        except (GroundingError, TypeError, ValueError) as e:
            raise ProtocolError(f"grounding view {i}: {e}") from None
    return frames, id_labels, objects


class ServerGrounding:
    """Keypoints grounded on the server from the RGB-D views each observation carries, as
    `GroundedKeypoints` grounds them in-process (`vls eval --keypoints grounding`): simulator-style
    segmentation ids with their labels (real cameras: SAM in the robot's stack, or here behind
    the same Segmenter interface), colour features, re-grounded every chunk."""

    def __init__(self, frames: list[RGBDFrame], id_labels: dict[int, str], objects: list[str],
                 kinds: tuple[str, ...] = ("centre",)) -> None:
        from vls.control.keypoints import GroundedKeypoints
        from vls.grounding.pipeline import Grounder
        from vls.grounding.segmentation import SimulatorSegmenter

        self.id_labels, self.frames = id_labels, frames
        self.inner = GroundedKeypoints(Grounder(SimulatorSegmenter(id_labels)),
                                       lambda: self.frames, objects, kinds)
        try:
            self.table_ = self.inner.table()
        except GroundingError as e:
            raise ProtocolError(f"grounding failed: {e}") from None

    def table(self) -> list[Keypoint]:
        return self.table_

    def update(self, frames: list[RGBDFrame], id_labels: dict[int, str]) -> None:
        if id_labels != self.id_labels:
            raise ProtocolError("grounding labels differ from the episode's; send reset=True")
        self.frames = frames

    def positions(self) -> Tensor:
        return self.inner.positions()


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
