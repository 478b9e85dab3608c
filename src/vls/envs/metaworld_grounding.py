"""A Meta-World scene as grounding sees it: calibrated views, object labels, ground truth.

Labels follow `MetaWorldEnv.scene_points()` where the reward programs need them: "drawer
handle" / "drawer body" / "drawer case", "door handle" / "door" / "door lock", "button" /
"button box", "window handle" (the sash's round bars) / "window" / "window frame", "puck".
Only rendered geoms (groups 0-2) are labelled; the robot, table and walls are not.

The goal of pick-place, push and reach is a point no camera shows (an invisible site), but the
policy observes it: Meta-World's observation carries it (`obs[36:39]`). `anchors` lists it as
the robot knows it from its own input, never re-grounded; it is what the protocol allows ("what
the policy itself observes"), and the only non-visual keypoint of this suite.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vls.envs.geometry import labelled_truth
from vls.envs.tabletop.grounding import frames  # noqa: F401  (any MuJoCo env's calibrated views)

CAPSULE, CYLINDER = 3, 5
_BODIES = {  # body name -> (geom name, geom type) -> label
    "drawer_link": lambda geom, kind: "drawer handle" if geom == "objGeom" else "drawer body",
    "drawercase_link": lambda geom, kind: "drawer case",
    "door_link": lambda geom, kind: "door handle" if geom == "handle" else "door",
    "doorlockB": lambda geom, kind: "door lock",
    "button": lambda geom, kind: "button" if geom == "btnGeom" else "button box",
    "buttonbox": lambda geom, kind: "button box",
    "windowb_a": lambda geom, kind: "window handle" if kind in (CAPSULE, CYLINDER) else "window",
    "windowb_b": lambda geom, kind: "window frame",
    "obj": lambda geom, kind: "puck",
}


def object_labels(env: Any) -> dict[int, str]:
    """Rendered geom id -> object label (see the module docstring)."""
    m = env.model
    out = {}
    for g in range(m.ngeom):
        if m.geom_group[g] > 2:
            continue
        piece = _BODIES.get(m.body(m.geom_bodyid[g]).name)
        if piece is not None:
            out[g] = piece(m.geom(g).name, int(m.geom_type[g]))
    return out


def present(env: Any) -> list[str]:
    """The labels of the scene's objects, each once, in geom order."""
    return list(dict.fromkeys(object_labels(env).values()))


def anchors(env: Any) -> list[tuple[str, np.ndarray]]:
    """`[("goal", xyz metres)]` for the tasks with a goal: the point the policy observes."""
    if not env.task.has_goal:
        return []
    return [("goal", np.asarray(env.env._target_pos, dtype=np.float64).copy())]


def ground_truth(env: Any, label: str) -> tuple[np.ndarray, Any]:
    """The object's reference centre (centre of its geoms' bounding box, metres) and a function
    `points [N, 3] -> [N]` distance to its surface."""
    return labelled_truth(env, object_labels(env), label)
