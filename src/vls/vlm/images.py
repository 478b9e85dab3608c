"""PNG bytes for the model: an RGB image `[H, W, 3]` uint8 (row 0 at the top) -> a PNG file.

Written with the standard library (zlib), deterministic: the same pixels give the same bytes,
so an image's sha256 in a cache key is stable across runs and machines.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MAX_SIDE = 4096


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def png_bytes(rgb: np.ndarray) -> bytes:
    """Encode `[H, W, 3]` (or `[H, W]` grey) uint8 pixels as PNG (8 bits, no filter)."""
    a = np.asarray(rgb)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"png_bytes needs [H, W, 3] uint8, got {a.shape} {a.dtype}")
    h, w = a.shape[:2]
    if not (0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise ValueError(f"image size {w} x {h} is out of range (1..{MAX_SIDE})")
    rows = np.concatenate([np.zeros((h, 1), np.uint8), np.ascontiguousarray(a).reshape(h, -1)],
                          axis=1)  # filter byte 0 before every row
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit RGB
    return (PNG_SIGNATURE + _chunk(b"IHDR", header)
            + _chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)) + _chunk(b"IEND", b""))


def as_png(image: object) -> bytes | None:
    """PNG bytes from PNG bytes or an RGB array; None stays None."""
    if image is None:
        return None
    if isinstance(image, bytes | bytearray):
        data = bytes(image)
        if not data.startswith(PNG_SIGNATURE):
            raise ValueError("image bytes are not a PNG file")
        return data
    return png_bytes(np.asarray(image))
