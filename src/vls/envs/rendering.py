"""Fast offscreen RGB-D and segmentation from named MuJoCo cameras, with their calibration.

Conventions: the camera model's (grounding/camera.py: rgb, z-depth in metres, K, OpenCV
cam_to_world), plus
  segmentation  `[H, W]` int32 geom id, -1 for background
Fast settings (DESIGN.md): no shadows, no multisampling, no reflections — a 224 x 224 Meta-World
frame drops from about 150 ms to about 11 ms on these CPUs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from vls.grounding.camera import backproject, intrinsics, project  # noqa: F401 (re-exported)

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera: x right, y up, looking along -z


@dataclass
class CameraView:
    name: str
    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    intrinsics: np.ndarray
    cam_to_world: np.ndarray


def fast_settings(model: Any) -> None:
    """Switch off the costly parts of MuJoCo's renderer for this model."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0


def camera_pose(model: Any, data: Any, name: str) -> np.ndarray:
    """`[4, 4]` cam_to_world in the OpenCV camera convention."""
    cid = model.camera(name).id
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[cid].reshape(3, 3) @ _MJ_TO_CV
    pose[:3, 3] = data.cam_xpos[cid]
    return pose


class Cameras:
    """Renders the named cameras of one model: `render(data) -> {name: CameraView}`."""

    def __init__(self, model: Any, names: tuple[str, ...], width: int = 224,
                 height: int = 224, upright: tuple[str, ...] = (),
                 hidden_groups: tuple[int, ...] = ()) -> None:
        """`upright`: cameras whose image comes out upside down (Meta-World's corner cameras);
        their images are turned 180 degrees and their pose turned with them, so K and
        cam_to_world still describe the returned pixels. `hidden_groups`: geom groups not drawn
        (robosuite's collision geoms are group 0, its visual meshes group 1)."""
        for n in names:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n) < 0:
                raise ValueError(f"no camera named {n!r} in the model")
        fast_settings(model)
        self.model, self.names = model, names
        self.width, self.height = width, height
        self.renderer = mujoco.Renderer(model, height, width)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.k = {n: intrinsics(float(model.camera(n).fovy[0]), width, height) for n in names}
        self.upright = set(upright)
        self.option = mujoco.MjvOption()
        for g in hidden_groups:
            self.option.geomgroup[g] = 0

    def render(self, data: Any, depth: bool = True, segmentation: bool = True
               ) -> dict[str, CameraView]:
        out = {}
        r = self.renderer
        for name in self.names:
            r.update_scene(data, camera=name, scene_option=self.option)
            rgb = r.render().copy()
            d = s = None
            if depth:
                r.enable_depth_rendering()
                r.update_scene(data, camera=name, scene_option=self.option)
                d = r.render().astype(np.float32)
                r.disable_depth_rendering()
                d[d >= self.model.vis.map.zfar * self.model.stat.extent * 0.99] = 0.0
            if segmentation:
                r.enable_segmentation_rendering()
                r.update_scene(data, camera=name, scene_option=self.option)
                seg = r.render()
                r.disable_segmentation_rendering()
                geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
                s = np.where(geom, seg[..., 0], -1).astype(np.int32)
            pose = camera_pose(self.model, data, name)
            if name in self.upright:  # a half turn about the optical axis (K is centred)
                rgb, d, s = (None if a is None else np.ascontiguousarray(a[::-1, ::-1])
                             for a in (rgb, d, s))
                pose[:3, :3] = pose[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
            out[name] = CameraView(name, rgb, d, s, self.k[name].copy(), pose)
        return out

    def close(self) -> None:
        """Free the renderer. mujoco's own `Renderer.close` destroys its GL context *before*
        freeing its render context, so the GL objects are then deleted on whichever context is
        current — another live renderer's — and that one renders garbage (seen with OSMesa when
        a renderer is garbage-collected while a newer one works). Free in the safe order."""
        r, self.renderer = getattr(self, "renderer", None), None
        if r is None:
            return
        if getattr(r, "_gl_context", None) is not None:
            r._gl_context.make_current()
        if getattr(r, "_mjr_context", None) is not None:
            r._mjr_context.free()
            r._mjr_context = None
        r.close()

    def __del__(self) -> None:
        self.close()
