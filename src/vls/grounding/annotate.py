"""The image the VLM reads: keypoints drawn as numbered marks on a view (ReKep's prompt image)."""

from __future__ import annotations

import numpy as np

from vls.grounding.camera import RGBDFrame
from vls.grounding.keypoints import GroundedKeypoint


def annotate(frame: RGBDFrame, keypoints: list[GroundedKeypoint], scale: int = 2) -> np.ndarray:
    """`[scale * H, scale * W, 3]` uint8: the frame's rgb, enlarged `scale` times so that the
    numbers stay legible, with each keypoint in front of the camera and inside the image drawn
    as a numbered disc (centres white on black, surface points black on white). Keypoints hidden
    behind something are drawn too: the number is what the model refers to."""
    from PIL import Image, ImageDraw

    h, w = frame.shape
    img = Image.fromarray(frame.rgb).resize((w * scale, h * scale), Image.Resampling.BILINEAR)
    draw = ImageDraw.Draw(img)
    r = max(5, round(min(h, w) * scale / 60))
    if not keypoints:
        return np.asarray(img)
    xyz = np.array([k.xyz for k in keypoints], dtype=np.float64)
    cam = (xyz - frame.cam_to_world[:3, 3]) @ frame.cam_to_world[:3, :3]  # world -> camera
    uv = (frame.project(xyz) + 0.5) * scale  # continuous image coordinates, enlarged
    for k, (u, v), z in zip(keypoints, uv, cam[:, 2], strict=True):
        if z <= 0 or not (0 <= u < w * scale and 0 <= v < h * scale):
            continue
        fill, ink = ((0, 0, 0), (255, 255, 255)) if k.kind == "centre" else \
            ((255, 255, 255), (0, 0, 0))
        draw.ellipse([u - r, v - r, u + r, v + r], fill=fill, outline=ink)
        text = str(k.id)
        box = draw.textbbox((0, 0), text)
        draw.text((u - (box[2] - box[0]) / 2, v - (box[3] - box[1]) / 2 - box[1]), text,
                  fill=ink)
    return np.asarray(img)
