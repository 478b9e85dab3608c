"""Open-vocabulary boxes to prompt SAM: OWLv2 through transformers (`Owlv2ForObjectDetection`),
one text query per object label, the best-scoring box per label above a threshold."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from vls.grounding.camera import GroundingError, RGBDFrame
from vls.grounding.segmentation import Box


class OwlDetector:
    def __init__(self, model: str | Path, threshold: float = 0.1, device: str = "cpu") -> None:
        import torch
        from transformers import Owlv2ForObjectDetection, Owlv2Processor

        try:
            self.model = Owlv2ForObjectDetection.from_pretrained(str(model)).to(device).eval()
            self.processor = Owlv2Processor.from_pretrained(str(model))
        except (OSError, ValueError) as e:
            raise GroundingError(f"cannot load OWLv2 from {model!r}: {e}") from e
        self.torch, self.threshold, self.device = torch, threshold, device

    def boxes(self, frame: RGBDFrame, labels: Iterable[str] | None) -> dict[str, Box]:
        if labels is None:
            raise GroundingError("the OWLv2 detector needs the object labels to look for")
        labels = list(labels)
        if not labels:
            return {}
        inputs = self.processor(text=[labels], images=frame.rgb, return_tensors="pt",
                                padding=True).to(self.device)
        with self.torch.no_grad():
            out = self.model(**inputs)
        h, w = frame.shape
        side = max(h, w)  # OWLv2 pads the image to a square at the bottom / right
        logits = out.logits[0].cpu()  # [Q, L] per query box, per label
        boxes = out.pred_boxes[0].cpu().numpy()  # [Q, 4] cx, cy, w, h in [0, 1] of the square
        scores = self.torch.sigmoid(logits).numpy()
        found: dict[str, Box] = {}
        for j, label in enumerate(labels):
            q = int(np.argmax(scores[:, j]))
            if scores[q, j] < self.threshold:
                continue
            cx, cy, bw, bh = boxes[q] * side
            u0, v0 = max(0.0, cx - bw / 2), max(0.0, cy - bh / 2)
            u1, v1 = min(float(w), cx + bw / 2), min(float(h), cy + bh / 2)
            if u1 > u0 and v1 > v0:
                found[label] = (float(u0), float(v0), float(u1), float(v1))
        return found
