"""The pinhole camera model of grounding: intrinsics, back-projection of depth, projection.

Conventions, fixed here and shared with the simulators' renderer (envs/rendering.py):
  rgb           `[H, W, 3]` uint8
  depth         `[H, W]` float32 metres along the optical axis (z-depth); 0 where nothing is hit
  intrinsics K  `[3, 3]` pinhole, pixel (u, v) with u to the right and v down; pixel (u, v)
                covers [u, u + 1) x [v, v + 1), its centre at (u + 0.5, v + 0.5)
  cam_to_world  `[4, 4]` OpenCV camera frame (x right, y down, z forward) -> world, metres
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class GroundingError(ValueError):
    """Bad grounding input: a clear message, never a crash deep inside numpy."""


def intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K from a vertical field of view (square pixels, principal point at the centre)."""
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def backproject(depth: np.ndarray, k: np.ndarray, cam_to_world: np.ndarray,
                mask: np.ndarray | None = None) -> np.ndarray:
    """World points `[N, 3]` of the pixels with finite depth > 0 (and in `mask`, if given),
    in row-major pixel order."""
    valid = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(valid if mask is None else (mask & valid))
    z = depth[v, u].astype(np.float64)
    x = (u + 0.5 - k[0, 2]) / k[0, 0] * z
    y = (v + 0.5 - k[1, 2]) / k[1, 1] * z
    cam = np.stack([x, y, z], axis=1)
    return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def project(points: np.ndarray, k: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Pixel coordinates `[N, 2]` (u, v; integer = a pixel's corner) of world points `[N, 3]`
    in front of the camera; the inverse of `backproject` (minus the +0.5 centring)."""
    world_to_cam = np.linalg.inv(cam_to_world)
    cam = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    uv = cam[:, :2] / cam[:, 2:3] * np.array([k[0, 0], k[1, 1]]) + k[:2, 2]
    return uv - 0.5


@dataclass
class RGBDFrame:
    """One calibrated view. `segmentation`: `[H, W]` int32 ids (-1 background) where the source
    has them (simulators); real cameras leave it None."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    segmentation: np.ndarray | None = None
    name: str = "camera"

    def __post_init__(self) -> None:
        self.validate()

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # (H, W)

    def validate(self) -> None:
        rgb, depth = np.asarray(self.rgb), np.asarray(self.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise GroundingError(f"{self.name}: rgb must be [H, W, 3] uint8, got "
                                 f"{rgb.shape} {rgb.dtype}")
        if depth.ndim != 2:
            raise GroundingError(f"{self.name}: depth must be [H, W], got {depth.shape}")
        if rgb.shape[:2] != depth.shape:
            raise GroundingError(f"{self.name}: rgb {rgb.shape[:2]} and depth {depth.shape} "
                                 "differ in size")
        if self.segmentation is not None and np.shape(self.segmentation) != depth.shape:
            raise GroundingError(f"{self.name}: segmentation {np.shape(self.segmentation)} and "
                                 f"depth {depth.shape} differ in size")
        if not np.issubdtype(depth.dtype, np.floating):
            raise GroundingError(f"{self.name}: depth must be float metres, got {depth.dtype}")
        if (np.nan_to_num(depth) < 0).any():
            raise GroundingError(f"{self.name}: depth must be >= 0 metres (0 = missing)")
        if not (np.nan_to_num(depth, posinf=0.0) > 0).any():
            raise GroundingError(f"{self.name}: depth has no valid pixel (all missing or NaN)")
        k, pose = np.asarray(self.intrinsics), np.asarray(self.cam_to_world)
        if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise GroundingError(f"{self.name}: intrinsics must be a finite [3, 3] pinhole K")
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise GroundingError(f"{self.name}: cam_to_world must be a finite [4, 4] matrix")
        self.depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)  # NaN: missing

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """World points `[N, 3]` of the (masked) pixels with depth."""
        if mask is not None and mask.shape != self.shape:
            raise GroundingError(f"{self.name}: mask {mask.shape} and depth {self.shape} "
                                 "differ in size")
        return backproject(self.depth, self.intrinsics, self.cam_to_world, mask)

    def project(self, points: np.ndarray) -> np.ndarray:
        return project(points, self.intrinsics, self.cam_to_world)
