"""A LIBERO scene as grounding sees it: calibrated views, object labels, ground truth.

Labels are LIBERO's instance names with spaces ("akita black bowl 1", "plate 1", "wooden
cabinet 1"): scenes hold several objects of one kind, and the BDDL goal names instances. Every
visual geom (robosuite's group 1, what the cameras draw) of an object's or fixture's body tree
carries its label; the robot, table, walls and floor are unlabelled.

The table is no object to ground (it fills half the view, and grounding drops such masks as
background), but instructions place things by it ("the bowl from table center"): `anchors`
gives its top's centre as a robot knows it, from the calibration of its workspace (fixed for the
scene, never read from the objects' state).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from vls.envs.geometry import labelled_truth
from vls.envs.rendering import Cameras
from vls.grounding.camera import RGBDFrame

VISUAL_GROUP = 1


def label(name: str) -> str:
    return name.replace("_", " ")


def _part(body: str, name: str) -> str | None:
    """The part a body of fixture `name` is (the words after its label), or None: a cabinet's
    sliding levels (`<name>_cabinet_top` -> "top drawer") and a stove's knob (`<name>_button`,
    the hinged part that turns it on)."""
    rest = body[len(name) + 1:] if body.startswith(name + "_") else ""
    m = re.fullmatch(r"cabinet_(top|middle|bottom)", rest)
    if m:
        return f"{m.group(1)} drawer"
    return "knob" if rest == "button" else None


def object_labels(env: Any) -> dict[int, str]:
    """Visual geom id -> label of the object or fixture whose body tree holds it; the parts an
    instruction names get their own: "wooden cabinet 1 top drawer" and, its smaller geom,
    "wooden cabinet 1 top drawer handle" (likewise middle and bottom); "flat stove 1 knob"."""
    m, raw = env.model, env.raw
    roots = {m.body(o.root_body).id: (label(n), n)
             for n, o in {**raw.objects_dict, **raw.fixtures_dict}.items()}
    out, parts = {}, {}
    for g in range(m.ngeom):
        if m.geom_group[g] != VISUAL_GROUP:
            continue
        b = int(m.geom_bodyid[g])
        while b and b not in roots:
            b = int(m.body_parentid[b])
        if b not in roots:
            continue
        lab, name = roots[b]
        part = _part(m.body(int(m.geom_bodyid[g])).name, name)
        out[g] = lab if part is None else f"{lab} {part}"
        if part is not None and part.endswith("drawer"):
            parts.setdefault(out[g], []).append(g)
    for lab, gs in parts.items():  # a drawer's smaller geom is its handle
        if len(gs) > 1:
            out[min(gs, key=lambda g: float(m.geom_rbound[g]))] = f"{lab} handle"
    return out


def anchors(env: Any) -> list[tuple[str, np.ndarray]]:
    """Calibrated scene points: `[("table", centre of the table top, metres)]`, or `[]` in a
    scene without a table (libero-object's objects stand on the floor)."""
    m, d = env.model, env.data
    try:
        g = m.geom("table_visual").id
    except KeyError:
        return []
    top = d.geom_xpos[g].copy()
    top[2] += m.geom_size[g][2]  # a box: half its height above its centre
    return [("table", top)]


def present(env: Any) -> list[str]:
    """The labels of the scene's objects and fixtures, in the BDDL order, each followed by
    its parts' (`object_labels`)."""
    labels = set(object_labels(env).values())
    out = []
    for n in (*env.raw.objects_dict, *env.raw.fixtures_dict):
        out.append(label(n))
        out += sorted(lab for lab in labels if lab.startswith(label(n) + " ")
                      and lab[len(label(n)) + 1:].split()[0] in ("top", "middle", "bottom",
                                                                 "knob"))
    return out


def frames(env: Any, cameras: Cameras) -> list[RGBDFrame]:
    """The cameras' views now, as grounding's calibrated RGB-D frames (with segmentation)."""
    return [RGBDFrame(v.rgb, v.depth, v.intrinsics, v.cam_to_world, v.segmentation, v.name)
            for v in cameras.render(env.data).values()]


def ground_truth(env: Any, name: str) -> tuple[np.ndarray, Any]:
    """The object's reference centre (centre of its visual geoms' bounding box, metres) and a
    function `points [N, 3] -> [N]` distance to their surface."""
    return labelled_truth(env, object_labels(env), name)
