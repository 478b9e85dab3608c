"""Keypoints that arrive with the observations: the controller's `KeypointSource` for a server.

The robot sends its keypoint table in each observation ("keypoints": xyz [K, 3] metres, labels
[K]; protocol.py) — the simulated robot sends the simulator's `StateKeypoints` table — or its
calibrated RGB-D views ("grounding"), which the server grounds (`ServerGrounding`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from vls.grounding.camera import GroundingError, RGBDFrame
from vls.rewards.program import Keypoint
from vls.serve.protocol import (
    MAX_OBJECTS,
    MAX_PIXELS,
    MAX_SEGMENT_IDS,
    MAX_VIEWS,
    ProtocolError,
)

Check = Callable[[np.ndarray, str], None]  # (xyz [K, 3] metres, what) -> None or ProtocolError


def _pixels(view: dict) -> int:
    shape = getattr(view.get("rgb"), "shape", None)
    if not (isinstance(shape, tuple) and len(shape) >= 2):
        return 0  # RGBDFrame names what is wrong with it
    return int(shape[0]) * int(shape[1])


def grounding_field(raw: dict) -> tuple[list[RGBDFrame], dict[int, str], list[str]]:
    """Validate the observation's "grounding" field -> (frames, segmentation id -> label,
    distinct objects in table order), or ProtocolError. The work grounding does grows with
    objects x views x pixels, so each is capped here, before any of it starts."""
    g = raw.get("grounding")
    if not isinstance(g, dict) or not {"views", "labels", "objects"} <= set(g):
        raise ProtocolError("the observation has neither 'keypoints' ({'xyz': [K, 3], 'labels': "
                            "[K]}) nor 'grounding' ({'views': [...], 'labels': {id: label}, "
                            "'objects': [label, ...]})")
    views, labels, objects = g["views"], g["labels"], g["objects"]
    if not (isinstance(views, list) and 0 < len(views) <= MAX_VIEWS):
        raise ProtocolError(f"grounding views must be a list of 1-{MAX_VIEWS} views")
    if not (isinstance(labels, dict) and isinstance(objects, list) and objects
            and all(isinstance(o, str) and 0 < len(o) <= 200 for o in objects)):
        raise ProtocolError("grounding labels must be {segmentation id: label} and objects a "
                            "non-empty list of labels (<= 200 characters each)")
    objects = list(dict.fromkeys(objects))  # duplicates merged: one mask per object and view
    if len(objects) > MAX_OBJECTS:
        raise ProtocolError(f"grounding objects has {len(objects)} distinct labels; at most "
                            f"{MAX_OBJECTS}")
    if len(labels) > MAX_SEGMENT_IDS:
        raise ProtocolError(f"grounding labels has {len(labels)} ids; at most {MAX_SEGMENT_IDS}")
    try:
        id_labels = {int(k): str(v) for k, v in labels.items()}
    except (TypeError, ValueError):
        raise ProtocolError("grounding labels keys must be integer segmentation ids") from None
    pixels = sum(_pixels(v) for v in views if isinstance(v, dict))
    if pixels > MAX_PIXELS:
        raise ProtocolError(f"grounding views have {pixels} pixels in all; at most {MAX_PIXELS}")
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
    the same Segmenter interface), colour features, tracked every chunk.

    The same grounder calls in the same order as in-process (ground, then one track per chunk
    on that chunk's views), but each track runs when its views arrive (`update`), so a failure
    or a keypoint outside the workspace (`check`) refuses the request before the episode
    changes; `positions()` hands the controller the tracked positions."""

    def __init__(self, frames: list[RGBDFrame], id_labels: dict[int, str], objects: list[str],
                 kinds: tuple[str, ...] = ("centre",), check: Check | None = None) -> None:
        from vls.grounding.pipeline import Grounder, to_table
        from vls.grounding.segmentation import SimulatorSegmenter

        self.id_labels, self.kinds, self.check = id_labels, kinds, check
        self.grounder = Grounder(SimulatorSegmenter(id_labels))
        try:
            grounding = self.grounder.ground(frames, objects)
        except GroundingError as e:
            raise ProtocolError(f"grounding failed: {e}") from None
        self.keypoints = [k for k in grounding.keypoints if k.kind in kinds]
        self.last: dict = {}  # label -> the object's cloud where its keypoints were placed
        self.table_ = to_table(self.keypoints, kinds)
        self._check(np.array([k.xyz for k in self.table_], dtype=np.float64).reshape(-1, 3),
                    "grounded keypoint")
        self.keypoints, self.xyz = self._track(frames)  # the first chunk's positions

    def _check(self, xyz: np.ndarray, what: str) -> None:
        if self.check is not None:
            self.check(xyz, what)

    def _track(self, frames: list[RGBDFrame]) -> tuple[list, np.ndarray]:
        try:
            keypoints = self.grounder.track(self.keypoints, frames, self.last)
        except GroundingError as e:
            raise ProtocolError(f"grounding failed: {e}") from None
        xyz = np.array([k.xyz for k in keypoints], dtype=np.float64).reshape(-1, 3)
        self._check(xyz, "tracked keypoint")
        return keypoints, xyz

    def table(self) -> list[Keypoint]:
        return self.table_

    def update(self, frames: list[RGBDFrame], id_labels: dict[int, str]) -> None:
        """Track the keypoints on the next chunk's views (ProtocolError leaves them as they
        were)."""
        if id_labels != self.id_labels:
            raise ProtocolError("grounding labels differ from the episode's; send reset=True")
        self.keypoints, self.xyz = self._track(frames)

    def positions(self) -> Tensor:
        return torch.tensor(self.xyz, dtype=torch.float32)  # [K, 3] metres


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
