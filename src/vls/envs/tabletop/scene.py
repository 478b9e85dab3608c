"""The tabletop scene, composed at run time from the installed Meta-World package's MJCF assets.

Meta-World's Sawyer (mocap end-effector, two-finger gripper) and table, with four articulated
parts — a drawer, a sliding window, a button box and a lever — and three 4 cm cubes (red, blue,
pink), plus three distractor objects parked under the table until a layout places them.

The assets' mesh paths are relative to Meta-World's `assets/<dir>/` folders, so the composed file
is written into a private temporary folder that mirrors that layout with symbolic links to the
package's `objects`, `scene` and `textures`. Part bodies are copied from the package's files with
their clashing names made unique (both the drawer and the lever call a geom `objGeom`).

World frame (Meta-World's): x to the robot's right, y away from the robot, z up; metres.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

CUBE_HALF = 0.02  # metres
CUBES = {"red": (0.85, 0.1, 0.1), "blue": (0.1, 0.25, 0.85), "pink": (0.95, 0.45, 0.7)}
DISTRACTORS = {  # unseen colours and shapes
    "green cylinder": ('type="cylinder" size="0.025 0.03"', (0.1, 0.7, 0.2)),
    "yellow sphere": ('type="sphere" size="0.025"', (0.95, 0.85, 0.1)),
    "orange box": ('type="box" size="0.03 0.02 0.025"', (1.0, 0.5, 0.05)),
}
# Default (training-centre) placement of the parts' bodies.
PART_POS = {
    "drawer": (-0.40, 0.88, 0.0),
    "window": (0.03, 0.93, 0.2),
    "buttonbox": (0.38, 0.45, 0.115),
    "lever": (0.34, 0.83, 0.0),
}
# Where each part is worked, relative to its base in x (the lever's hinge sits 12 cm to the
# side): swapping parts left / right mirrors this point, not the base.
PART_X_OFFSET = {"drawer": 0.0, "window": 0.0, "buttonbox": 0.0, "lever": 0.12}
JOINTS = {"drawer": "drawer_slide", "window": "window_slide", "buttonbox": "button_slide",
          "lever": "lever_hinge"}
PARKED_Z = -1.0  # distractors and unused objects wait below the floor
# Meta-World's compiler settings take inertia from geom groups 4-5 only: state it for our bodies.
INERTIA = '<inertial pos="0 0 0" mass="0.05" diaginertia="1.3e-5 1.3e-5 1.3e-5"/>'


def metaworld_assets() -> Path:
    import metaworld

    root = Path(metaworld.__file__).parent / "assets"
    if not (root / "objects" / "assets" / "xyz_base.xml").exists():
        raise FileNotFoundError(f"Meta-World's assets are not where expected: {root}")
    return root


def _body(root: Path, file: str, renames: dict[str, str]) -> str:
    """The inner XML of one of Meta-World's `<mujocoinclude>` body files, names made unique."""
    text = (root / "objects" / "assets" / file).read_text()
    text = text.split("<mujocoinclude>", 1)[1].rsplit("</mujocoinclude>", 1)[0]
    for old, new in renames.items():
        text = text.replace(f'name="{old}"', f'name="{new}"')
    return text


def compose(root: Path) -> str:
    """The scene's MJCF text (to be saved in a folder one level below the asset root)."""
    parts = {
        "drawer": _body(root, "drawer.xml", {"objGeom": "drawer_handle", "goal_slidey":
                                             JOINTS["drawer"]}),
        "window": _body(root, "window_horiz.xml", {"window_slide": JOINTS["window"],
                                                   "handleOpenStart": "window_handle_left",
                                                   "handleCloseStart": "window_handle_right"}),
        "buttonbox": _body(root, "buttonbox.xml", {"btnbox_joint": JOINTS["buttonbox"],
                                                   "btnGeom": "button_geom"}),
        "lever": _body(root, "lever.xml", {"objGeom": "lever_handle", "LeverAxis":
                                           JOINTS["lever"], "leverStart": "lever_tip"}),
    }
    bodies = "\n".join(
        f'<body name="{name}_part" pos="{" ".join(map(str, PART_POS[name]))}">{xml}</body>'
        for name, xml in parts.items())
    cubes = "\n".join(
        f'<body name="{c}_cube" pos="0 0.6 {CUBE_HALF}"><freejoint name="{c}_cube_free"/>{INERTIA}'
        f'<geom name="{c}_cube" type="box" size="{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}" '
        f'rgba="{r} {g} {b} 1" mass="0.05" friction="2 0.1 0.002" condim="4"/></body>'
        for c, (r, g, b) in CUBES.items())
    distractors = "\n".join(
        f'<body name="{key}" pos="{0.2 * i} 0 {PARKED_Z}" gravcomp="1">'
        f'<freejoint name="{key}_free"/>'
        f'{INERTIA}<geom name="{key}" {shape} rgba="{r} {g} {b} 1" mass="0.05" condim="4"/>'
        f'</body>'
        for i, (key, (shape, (r, g, b))) in enumerate(
            (n.replace(" ", "_"), v) for n, v in DISTRACTORS.items()))
    deps = ["drawer", "window", "buttonbox", "lever", "xyz_base"]
    includes = "\n".join(f'<include file="../objects/assets/{d}_dependencies.xml"/>'
                         for d in deps)
    return f"""<mujoco model="vls_tabletop">
  <include file="../scene/basic_scene.xml"/>
  {includes}
  <worldbody>
    <include file="../objects/assets/xyz_base.xml"/>
    <camera name="front" pos="-0.7 0.05 1.0" xyaxes="0.650 -0.760 0 0.546 0.467 0.696" fovy="55"/>
    <camera name="overhead" pos="0 0.66 1.35" xyaxes="1 0 0 0 1 0" fovy="55"/>
    <camera name="side" pos="0.75 0.15 0.85" xyaxes="0.555 0.832 0 -0.552 0.368 0.748" fovy="55"/>
    {bodies}
    {cubes}
    {distractors}
  </worldbody>
  <actuator>
    <position ctrllimited="true" ctrlrange="-1 1" joint="r_close" kp="400" user="1"/>
    <position ctrllimited="true" ctrlrange="-1 1" joint="l_close" kp="400" user="1"/>
  </actuator>
  <equality>
    <weld body1="mocap" body2="hand" solref="0.02 1"/>
  </equality>
</mujoco>
"""


@functools.cache
def scene_path() -> Path:
    """Write the composed scene once per process and return its path."""
    root = metaworld_assets()
    tmp = Path(tempfile.mkdtemp(prefix="vls-tabletop-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    for sub in ("objects", "scene", "textures"):
        (tmp / sub).symlink_to(root / sub, target_is_directory=True)
    (tmp / "vls").mkdir()
    path = tmp / "vls" / "tabletop.xml"
    path.write_text(compose(root))
    return path


def load_model():
    import mujoco

    return mujoco.MjModel.from_xml_path(str(scene_path()))
