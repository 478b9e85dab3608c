"""Simulated benchmarks: the CALVIN-like tabletop and Meta-World under position shifts.

MuJoCo picks its OpenGL backend when it is first imported: this package defaults it to OSMesa
(software rendering, Debian's libosmesa6), which works on machines without a GPU or display.
Set MUJOCO_GL (egl, glfw) before importing vls.envs to choose another.
"""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
