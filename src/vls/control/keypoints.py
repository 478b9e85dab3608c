"""Keypoint sources for the controller: a table at the start of an episode, positions per chunk.

`StateKeypoints` reads the simulator state (`env.scene_points()`: label -> xyz metres) and tracks
each keypoint by its label, so rewards follow objects that move. `GroundedKeypoints` grounds them
from RGB-D views (masks, features, back-projection, clustering) and tracks them per chunk.
"""

from __future__ import annotations

import time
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


class GroundedKeypoints:
    """Keypoints grounded from RGB-D views (`vls.grounding`), tracked every chunk.

    `views()` returns the current calibrated frames (e.g. the simulator's cameras); `labels` the
    objects to ground (None: whatever the segmenter finds). `table()` grounds and returns the
    keypoint table: with `kinds=("centre",)` one keypoint per object under its label, with
    `("centre", "surface")` ReKep's full set (what a VLM reads from the annotated image, and
    the offline compiler). `positions()` tracks them on fresh views.
    """

    def __init__(self, grounder: Any, views: Any, labels: list[str] | None = None,
                 kinds: tuple[str, ...] = ("centre",),
                 anchors: list[tuple[str, Any]] | None = None) -> None:
        """`anchors`: fixed, calibrated points of the workspace `(label, xyz metres)` listed
        after the grounded ones (e.g. the table's centre), never re-grounded."""
        self.grounder, self.views, self.labels, self.kinds = grounder, views, labels, kinds
        self.anchors = [(label, tuple(float(v) for v in xyz)) for label, xyz in anchors or []]
        self.keypoints: list = []
        self.last: dict = {}  # label -> the object's cloud where its keypoints were placed
        self.grounding = None
        self.ms: list[float] = []  # wall time of each call (views + grounding), ms

    def table(self) -> list[Keypoint]:
        from vls.grounding.pipeline import to_table

        t0 = time.perf_counter()
        self.grounding = self.grounder.ground(self.views(), self.labels)
        self.last = {}
        self.keypoints = [k for k in self.grounding.keypoints if k.kind in self.kinds]
        self.ms.append(1000 * (time.perf_counter() - t0))
        table = to_table(self.keypoints, self.kinds)
        return table + [Keypoint(len(table) + i, label, xyz)
                        for i, (label, xyz) in enumerate(self.anchors)]

    def positions(self) -> Tensor:
        if not self.keypoints:
            raise ValueError("call table() before positions()")
        t0 = time.perf_counter()
        self.keypoints = self.grounder.track(self.keypoints, self.views(), self.last)
        self.ms.append(1000 * (time.perf_counter() - t0))
        return torch.tensor([k.xyz for k in self.keypoints] + [xyz for _, xyz in self.anchors],
                            dtype=torch.float32)
