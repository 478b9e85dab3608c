"""Segmentation backends behind one interface: `segment(frame, labels) -> list[Mask]`.

- `SimulatorSegmenter`: the renderer's per-pixel ids mapped to object labels — ground truth, as
  ReKep uses in simulation.
- `SamSegmenter`: SAM through transformers (`SamModel`), prompted with one box per object (from a
  `BoxSource`: a detector, the VLM, or the simulator's boxes), or with a grid of points
  (automatic mask generation, unlabelled masks "object N").
`filter_masks` drops masks that are too small, too large (background, table) or unlabelled.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from vls.grounding.camera import GroundingError, RGBDFrame

Box = tuple[float, float, float, float]  # pixels: u0, v0, u1, v1 (corners, u right, v down)


@dataclass
class Mask:
    label: str
    mask: np.ndarray  # [H, W] bool
    score: float = 1.0

    @property
    def pixels(self) -> int:
        return int(self.mask.sum())

    def box(self) -> Box:
        v, u = np.nonzero(self.mask)
        return float(u.min()), float(v.min()), float(u.max() + 1), float(v.max() + 1)


class Segmenter(Protocol):
    name: str

    def segment(self, frame: RGBDFrame, labels: Iterable[str] | None = None) -> list[Mask]: ...


class BoxSource(Protocol):
    def boxes(self, frame: RGBDFrame, labels: Iterable[str] | None) -> dict[str, Box]: ...


def filter_masks(masks: list[Mask], shape: tuple[int, int], min_pixels: int = 12,
                 max_fraction: float = 0.35) -> list[Mask]:
    """Keep labelled masks with at least `min_pixels` pixels and at most `max_fraction` of the
    image (larger ones are the table, the floor or the robot's base)."""
    limit = max_fraction * shape[0] * shape[1]
    return [m for m in masks if m.label and min_pixels <= m.pixels <= limit]


class SimulatorSegmenter:
    """Masks from a simulator's segmentation ids (`frame.segmentation`) and an id -> label map;
    ids that map to the same label form one object."""

    name = "simulator"

    def __init__(self, id_labels: Mapping[int, str]) -> None:
        self.id_labels = dict(id_labels)
        self.by_label: dict[str, list[int]] = {}
        for i, label in self.id_labels.items():
            self.by_label.setdefault(label, []).append(i)

    def segment(self, frame: RGBDFrame, labels: Iterable[str] | None = None) -> list[Mask]:
        if frame.segmentation is None:
            raise GroundingError(f"{frame.name}: the simulator segmenter needs the frame's "
                                 "segmentation ids (render with segmentation=True)")
        wanted = list(self.by_label) if labels is None else list(labels)
        return [Mask(label, np.isin(frame.segmentation, self.by_label[label]))
                for label in wanted if label in self.by_label]


class SimulatorBoxes:
    """Ground-truth boxes from a simulator segmenter (to prompt SAM without a detector)."""

    def __init__(self, segmenter: SimulatorSegmenter, min_pixels: int = 12) -> None:
        self.segmenter, self.min_pixels = segmenter, min_pixels

    def boxes(self, frame: RGBDFrame, labels: Iterable[str] | None) -> dict[str, Box]:
        return {m.label: m.box() for m in self.segmenter.segment(frame, labels)
                if m.pixels >= self.min_pixels}


class SamSegmenter:
    """SAM (transformers `SamModel` + `SamProcessor`) from a local folder or a hub id."""

    name = "sam"

    def __init__(self, model: str | Path, boxes: BoxSource | None = None, grid: int = 8,
                 min_score: float = 0.5, device: str = "cpu") -> None:
        import torch
        from transformers import SamModel, SamProcessor

        try:
            self.model = SamModel.from_pretrained(str(model)).to(device).eval()
            self.processor = SamProcessor.from_pretrained(str(model))
        except (OSError, ValueError) as e:
            raise GroundingError(f"cannot load SAM from {model!r}: {e}") from e
        self.torch, self.device = torch, device
        self.box_source, self.grid, self.min_score = boxes, grid, min_score

    def _run(self, rgb: np.ndarray, **prompts) -> tuple[np.ndarray, np.ndarray]:
        """Masks `[N, H, W]` bool and scores `[N]`: the best of SAM's three per prompt."""
        inputs = self.processor(images=rgb, return_tensors="pt", **prompts).to(self.device)
        with self.torch.no_grad():
            out = self.model(pixel_values=inputs["pixel_values"], multimask_output=True,
                             **{k: inputs[k] for k in ("input_boxes", "input_points")
                                if k in inputs})
        masks = self.processor.image_processor.post_process_masks(
            out.pred_masks.cpu(), inputs["original_sizes"].cpu(),
            inputs["reshaped_input_sizes"].cpu())[0]  # [N, 3, H, W]
        scores = out.iou_scores[0].cpu()  # [N, 3]
        best = scores.argmax(dim=-1)
        idx = self.torch.arange(len(best))
        return masks[idx, best].numpy().astype(bool), scores[idx, best].numpy()

    def segment(self, frame: RGBDFrame, labels: Iterable[str] | None = None) -> list[Mask]:
        if self.box_source is not None:
            boxes = self.box_source.boxes(frame, labels)
            if not boxes:
                return []
            names = list(boxes)
            masks, scores = self._run(frame.rgb, input_boxes=[[list(boxes[n]) for n in names]])
            return [Mask(n, m, float(s)) for n, m, s in zip(names, masks, scores, strict=True)
                    if s >= self.min_score]
        return self.automatic(frame)

    def automatic(self, frame: RGBDFrame) -> list[Mask]:
        """Automatic mask generation: a `grid x grid` lattice of point prompts, masks above
        `min_score`, near-duplicates (IoU > 0.8) dropped, best first; labels "object N"."""
        h, w = frame.shape
        us = (np.arange(self.grid) + 0.5) * w / self.grid
        vs = (np.arange(self.grid) + 0.5) * h / self.grid
        points = [[[float(u), float(v)]] for v in vs for u in us]
        masks, scores = self._run(frame.rgb, input_points=[points])
        kept: list[Mask] = []
        for i in np.argsort(-scores):
            m = masks[i]
            if scores[i] < self.min_score or not m.any():
                continue
            if any((m & k.mask).sum() > 0.8 * (m | k.mask).sum() for k in kept):
                continue
            kept.append(Mask(f"object {len(kept)}", m, float(scores[i])))
        return kept
