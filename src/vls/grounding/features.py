"""Dense per-pixel features behind one interface: `features(rgb [H, W, 3] uint8) -> [H, W, C]`
float32.

- `Dinov2Features`: DINOv2 through transformers (`Dinov2Model`), local folder or hub id; the
  image resized to a whole number of patches, patch tokens `[h, w, C]` upsampled (bilinear) to
  pixels, as ReKep does.
- `ColorFeatures`: the weight-free fallback of the embedded default: colour (RGB in [0, 1]),
  chromaticity (colour without brightness) and a 5 x 5 box-blurred colour (local context).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F

from vls.grounding.camera import GroundingError

IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


class FeatureExtractor(Protocol):
    name: str

    def features(self, rgb: np.ndarray) -> np.ndarray: ...


def _check(rgb: np.ndarray) -> torch.Tensor:
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise GroundingError(f"features need an [H, W, 3] uint8 image, got {rgb.shape} "
                             f"{rgb.dtype}")
    return torch.from_numpy(np.array(rgb)).permute(2, 0, 1)[None].float() / 255.0  # a copy


class ColorFeatures:
    name = "color"
    dim = 9

    def features(self, rgb: np.ndarray) -> np.ndarray:
        x = _check(rgb)  # [1, 3, H, W] in [0, 1]
        chroma = x / x.sum(dim=1, keepdim=True).clamp_min(1e-3)
        blur = F.avg_pool2d(F.pad(x, (2, 2, 2, 2), mode="replicate"), 5, stride=1)
        return torch.cat([x, chroma, blur], dim=1)[0].permute(1, 2, 0).numpy()


class Dinov2Features:
    name = "dinov2"

    def __init__(self, model: str | Path, size: int = 224, device: str = "cpu") -> None:
        from transformers import Dinov2Model

        try:
            self.model = Dinov2Model.from_pretrained(str(model)).to(device).eval()
        except (OSError, ValueError) as e:
            raise GroundingError(f"cannot load DINOv2 from {model!r}: {e}") from e
        self.patch = int(self.model.config.patch_size)
        self.size = max(self.patch, size // self.patch * self.patch)  # short side, in pixels
        self.mean, self.std = IMAGENET_MEAN, IMAGENET_STD
        try:  # the checkpoint's own normalisation where it ships a preprocessor config
            from transformers import AutoImageProcessor

            proc = AutoImageProcessor.from_pretrained(str(model))
            self.mean, self.std = tuple(proc.image_mean), tuple(proc.image_std)
        except (OSError, ValueError, AttributeError, TypeError):
            pass
        self.device = device
        self.dim = int(self.model.config.hidden_size)

    def features(self, rgb: np.ndarray) -> np.ndarray:
        x = _check(rgb)
        h, w = rgb.shape[:2]
        scale = self.size / min(h, w)
        gh = max(1, round(h * scale / self.patch))
        gw = max(1, round(w * scale / self.patch))
        x = F.interpolate(x, size=(gh * self.patch, gw * self.patch), mode="bilinear",
                          align_corners=False)
        x = (x - torch.tensor(self.mean).view(1, 3, 1, 1)) / torch.tensor(self.std).view(1, 3, 1, 1)
        with torch.no_grad():
            tokens = self.model(pixel_values=x.to(self.device)).last_hidden_state  # [1, 1+n, C]
        grid = tokens[:, -gh * gw:].reshape(1, gh, gw, -1).permute(0, 3, 1, 2)  # patch tokens
        up = F.interpolate(grid.float().cpu(), size=(h, w), mode="bilinear", align_corners=False)
        return up[0].permute(1, 2, 0).numpy()
