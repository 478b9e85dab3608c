"""Episode videos with the controller's state drawn on them (stage, reward, lambda, success).

Frames are `(rgb [H, W, 3] uint8, text)`; the text is drawn on a dark band under the image with
Pillow's built-in font, and the video written as MP4 (H.264, through imageio-ffmpeg's bundled
ffmpeg: `pip install 'vls[plot]'`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def annotate(rgb: np.ndarray, text: str, band: int = 18) -> np.ndarray:
    from PIL import Image, ImageDraw

    h, w, _ = rgb.shape
    img = Image.new("RGB", (w, h + band), (20, 20, 20))
    img.paste(Image.fromarray(np.ascontiguousarray(rgb)), (0, 0))
    ImageDraw.Draw(img).text((4, h + 3), text, fill=(255, 255, 255))
    return np.asarray(img)


def write_video(frames: list[tuple[np.ndarray, str]], path: str | Path, fps: int = 20) -> Path:
    if not frames:
        raise ValueError("no frames to write")
    try:
        import imageio.v2 as imageio
    except ImportError as e:
        raise RuntimeError("videos need imageio: pip install 'vls[plot]'") from e
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [annotate(rgb, text) for rgb, text in frames]
    h, w = images[0].shape[:2]
    pad = [(0, (-h) % 16), (0, (-w) % 16), (0, 0)]  # H.264 wants multiples of 16 (macro blocks)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                            macro_block_size=1) as writer:
        for im in images:
            writer.append_data(np.pad(im, pad))
    return path
