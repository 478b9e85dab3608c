"""The grounding pipeline: calibrated views -> masks -> features -> object clouds -> keypoints.

`Grounder.ground(frames)` proposes keypoints at an episode's start; `Grounder.track(keypoints,
frames)` re-grounds them on new views between chunks (masks and back-projection only: tracking
needs no features), so rewards follow objects that move.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from vls.grounding.camera import GroundingError, RGBDFrame
from vls.grounding.features import ColorFeatures, FeatureExtractor
from vls.grounding.keypoints import (
    GroundedKeypoint,
    ObjectCloud,
    ProposalConfig,
    propose,
    track,
)
from vls.grounding.segmentation import Mask, Segmenter, filter_masks
from vls.rewards.program import Keypoint


@dataclass
class Grounding:
    keypoints: list[GroundedKeypoint]
    clouds: list[ObjectCloud]
    masks: dict[str, list[Mask]]  # view name -> its kept masks
    ms: float  # wall time of the whole call
    missing: list[str] = field(default_factory=list)  # asked-for labels that got no keypoint


def to_table(keypoints: list[GroundedKeypoint], kinds: tuple[str, ...] = ("centre", "surface")
             ) -> list[Keypoint]:
    """The reward programs' keypoint table (ids renumbered 0..K-1 over the kinds kept)."""
    kept = [k for k in keypoints if k.kind in kinds]
    return [Keypoint(i, k.label, k.xyz) for i, k in enumerate(kept)]


class Grounder:
    def __init__(self, segmenter: Segmenter, features: FeatureExtractor | None = None,
                 config: ProposalConfig | None = None, min_pixels: int = 12,
                 max_fraction: float = 0.35) -> None:
        self.segmenter = segmenter
        self.features = features or ColorFeatures()
        self.config = config or ProposalConfig()
        self.min_pixels, self.max_fraction = min_pixels, max_fraction

    def clouds(self, frames: list[RGBDFrame], labels: Iterable[str] | None = None,
               with_features: bool = True) -> tuple[list[ObjectCloud], dict[str, list[Mask]]]:
        if not frames:
            raise GroundingError("grounding needs at least one RGB-D view")
        labels = None if labels is None else list(labels)
        order: list[str] = []
        parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        views: dict[str, list[str]] = {}
        kept_masks = {}
        for frame in frames:
            masks = filter_masks(self.segmenter.segment(frame, labels), frame.shape,
                                 self.min_pixels, self.max_fraction)
            kept_masks[frame.name] = masks
            feats = self.features.features(frame.rgb) if with_features and masks else None
            for m in masks:
                if m.mask.shape != frame.shape:
                    raise GroundingError(f"{frame.name}: mask {m.mask.shape} and depth "
                                         f"{frame.shape} differ in size")
                pts = frame.points(m.mask)
                valid = m.mask & (frame.depth > 0)
                f = feats[valid] if feats is not None else np.zeros((len(pts), 0))
                if m.label not in parts:
                    order.append(m.label)
                parts.setdefault(m.label, []).append((pts, f))
                views.setdefault(m.label, []).append(frame.name)
        if labels is not None:
            order = [lab for lab in labels if lab in parts]
        clouds = [ObjectCloud(lab, np.concatenate([p for p, _ in parts[lab]]),
                              np.concatenate([f for _, f in parts[lab]]), views[lab])
                  for lab in order]
        return clouds, kept_masks

    def ground(self, frames: list[RGBDFrame], labels: Iterable[str] | None = None) -> Grounding:
        t0 = time.perf_counter()
        labels = None if labels is None else list(labels)
        clouds, masks = self.clouds(frames, labels)
        with _one_thread():
            keypoints = propose(clouds, self.config)
        if not keypoints:
            raise GroundingError("no object in view got keypoints (masks empty, filtered as too "
                                 "small / large, or without depth)")
        found = {k.object for k in keypoints}
        missing = [lab for lab in (labels or []) if lab not in found]
        return Grounding(keypoints, clouds, masks, 1000 * (time.perf_counter() - t0), missing)

    def track(self, keypoints: list[GroundedKeypoint], frames: list[RGBDFrame],
              last: dict | None = None) -> list[GroundedKeypoint]:
        """`last`: the caller's memory of each object's cloud (`vls.grounding.keypoints.track`);
        None: every keypoint follows its object's visible box centre."""
        objects = list(dict.fromkeys(k.object for k in keypoints))
        clouds, _ = self.clouds(frames, objects, with_features=False)
        with _one_thread():
            return track(keypoints, clouds, self.config, last)


def _one_thread():
    """Clustering a few thousand points gains nothing from threads, and OpenMP threads that
    spin on shared cores (parallel episode workers) cost up to seconds per call."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1)
