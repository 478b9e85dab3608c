"""The tabletop scene as grounding sees it: calibrated views, object labels, ground truth.

Labels split the articulated parts where the reward programs need their pieces, with the names
`TabletopEnv.scene_points()` uses: "drawer handle" / "drawer body", "window handle" / "window",
"button" (its cap) / "button box", "lever" (its knob) / "lever arm" / "lever base"; cubes and
distractors by name. Only rendered geoms (groups 0-2) are labelled: collision geoms are unseen.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vls.envs.geometry import labelled_truth
from vls.envs.rendering import Cameras
from vls.envs.tabletop.scene import PARKED_Z
from vls.grounding.camera import RGBDFrame

_PIECES = {  # (part label, body name, geom name or geom type) -> finer label
    "drawer": lambda body, geom, kind: "drawer handle" if geom == "drawer_handle" else
    "drawer body",
    "window": lambda body, geom, kind: "window handle" if body == "windowb_a" and kind in (3, 5)
    else "window",
    "button box": lambda body, geom, kind: "button" if geom == "button_geom" else "button box",
    "lever": lambda body, geom, kind: "lever" if geom == "lever_handle" else
    ("lever arm" if body == "lever_link1" else "lever base"),
}


def object_labels(env: Any) -> dict[int, str]:
    """Rendered geom id -> object label (see the module docstring)."""
    m = env.model
    out = {}
    for g, label in env.geom_labels().items():
        if m.geom_group[g] > 2:
            continue
        piece = _PIECES.get(label)
        out[g] = piece(m.body(m.geom_bodyid[g]).name, m.geom(g).name, int(m.geom_type[g])) \
            if piece else label
    return out


def present(env: Any) -> list[str]:
    """The labels of the objects in the scene now (parked distractors are not)."""
    labels = object_labels(env)
    seen = {}
    for g, label in labels.items():
        if env.data.geom_xpos[g][2] > PARKED_Z / 2:
            seen.setdefault(label, None)
    return list(seen)


def frames(env: Any, cameras: Cameras) -> list[RGBDFrame]:
    """The cameras' views now, as grounding's calibrated RGB-D frames (with segmentation)."""
    return [RGBDFrame(v.rgb, v.depth, v.intrinsics, v.cam_to_world, v.segmentation, v.name)
            for v in cameras.render(env.data).values()]


def ground_truth(env: Any, label: str) -> tuple[np.ndarray, Any]:
    """The object's reference centre (centre of its geoms' bounding box, metres) and a function
    `points [N, 3] -> [N]` distance to its surface."""
    return labelled_truth(env, object_labels(env), label)
