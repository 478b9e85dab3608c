"""`TabletopEnv`: the CALVIN-like tabletop with gymnasium's API.

Action `[4]` in [-1, 1]: delta xyz of the mocap target (1 cm per unit, clipped to the workspace)
and the gripper (+1 close, -1 open), as in Meta-World. 5 physics steps of 2.5 ms per action.

Observation: the state vector `[41]`, fields in `STATE_FIELDS` order:
  tcp xyz (3), gripper opening in metres (1), red / blue / pink cube xyz (9) and quaternion wxyz
  (12), drawer / window / button / lever state as a fraction of the joint range (4), drawer
  handle / window handle / button / lever tip xyz (12). Images come from `cameras()`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.spaces import Box

from vls.envs.rendering import Cameras
from vls.envs.tabletop.layouts import OOD_KINDS, Layout, sample_layout
from vls.envs.tabletop.scene import CUBE_HALF, CUBES, DISTRACTORS, JOINTS, PARKED_Z, load_model
from vls.envs.tabletop.tasks import TASKS, fraction_to_q, part_fraction, success

PARTS = ("drawer", "window", "buttonbox", "lever")
HANDLES = {"drawer": ("geom", "drawer_handle"), "window": ("site", "window_handle_left"),
           "buttonbox": ("geom", "button_geom"), "lever": ("site", "lever_tip")}
STATE_FIELDS = (("tcp", 3), ("gripper", 1), ("cube_pos", 9), ("cube_quat", 12),
                ("part_state", 4), ("handle_pos", 12))
MOCAP_LOW, MOCAP_HIGH = np.array([-0.5, 0.15, 0.05]), np.array([0.5, 1.0, 0.5])
HAND_INIT = np.array([0.0, 0.5, 0.2])
CAMERAS = ("front", "overhead")
GROUNDING_CAMERAS = ("front", "overhead", "side")  # a third view: fewer hidden sides
FRAME_SKIP = 5


class TabletopError(ValueError):
    pass


def state_slices() -> dict[str, slice]:
    out, i = {}, 0
    for name, n in STATE_FIELDS:
        out[name] = slice(i, i + n)
        i += n
    return out


class TabletopEnv(gym.Env):
    metadata: ClassVar[dict[str, list]] = {"render_modes": []}

    def __init__(self, task: str, ood: str = "none", max_steps: int = 200) -> None:
        if task not in TASKS:
            raise TabletopError(f"unknown tabletop task {task!r}; known: {sorted(TASKS)}")
        if ood not in OOD_KINDS:
            raise TabletopError(f"unknown perturbation {ood!r}; known: {OOD_KINDS}")
        self.task, self.ood, self.max_steps = TASKS[task], ood, max_steps
        self.model = load_model()
        self.data = mujoco.MjData(self.model)
        weld = self.model.eq_type == mujoco.mjtEq.mjEQ_WELD  # as Meta-World's reset_mocap_welds
        self.model.eq_data[weld] = [0, 0, 0, 0, 0, 0, -1, 0, 0, 0, 5.0]
        self._mocap = self.model.body_mocapid[self.model.body("mocap").id]
        self._default_rgba = {c: self.model.geom(f"{c}_cube").rgba.copy() for c in CUBES}
        self._default_mat = self.model.mat_rgba.copy()
        self.action_space = Box(-1.0, 1.0, (4,), dtype=np.float32)
        n = sum(k for _, k in STATE_FIELDS)
        self.observation_space = Box(-np.inf, np.inf, (n,), dtype=np.float64)
        self.layout: Layout | None = None
        self.start_cubes: dict[str, tuple] = {}
        self.steps = 0
        self.instruction = self.task.instructions[0]

    # -- layout ------------------------------------------------------------------------------
    def _qadr(self, joint: str) -> int:
        return int(self.model.jnt_qposadr[self.model.joint(joint).id])

    def _place_free(self, joint: str, xyz: tuple) -> None:
        a = self._qadr(joint)
        self.data.qpos[a:a + 7] = [*xyz, 1, 0, 0, 0]

    def _apply(self, layout: Layout) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for p in PARTS:
            m.body(f"{p}_part").pos = layout.part_pos[p]
            d.qpos[self._qadr(JOINTS[p])] = fraction_to_q(m, p, layout.part_state[p])
        for c, (x, y) in layout.cubes.items():
            self._place_free(f"{c}_cube_free", (x, y, CUBE_HALF))
        for i, n in enumerate(DISTRACTORS):
            key = n.replace(" ", "_")
            xy = layout.distractors.get(n)
            self._place_free(f"{key}_free", (*xy, 0.03) if xy else (0.2 * i, 0.0, PARKED_Z))
            # parked below the floor: floating (gravity compensated) and colliding with nothing
            m.body_gravcomp[m.body(key).id] = 0.0 if xy else 1.0
            m.geom(key).contype = m.geom(key).conaffinity = 1 if xy else 0
        for c in CUBES:
            m.geom(f"{c}_cube").rgba[:3] = layout.cube_rgba.get(c, self._default_rgba[c][:3])
        m.mat_rgba[:] = self._default_mat
        for name, rgb in layout.material_rgba.items():
            m.material(name).rgba[:3] = rgb
        mujoco.mj_forward(m, d)
        for _ in range(50):  # bring the hand to its start, gripper open (Meta-World's _reset_hand)
            d.mocap_pos[self._mocap] = HAND_INIT
            d.mocap_quat[self._mocap] = [1, 0, 1, 0]
            d.ctrl[:] = [-1, 1]
            mujoco.mj_step(m, d, FRAME_SKIP)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        s = 0 if seed is None else int(seed)
        self.layout = sample_layout(self.task, self.ood, s)
        self._apply(self.layout)
        self.start_cubes = {c: tuple(self.data.body(f"{c}_cube").xpos) for c in CUBES}
        self.steps = 0
        self.instruction = self.layout.instruction
        return self.state(), {"task": self.task.name, "instruction": self.instruction,
                              "seed": s, "ood": self.ood, "layout": self.layout.to_dict()}

    # -- dynamics ----------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if a.shape != (4,) or not np.isfinite(a).all():
            raise TabletopError(f"action must be 4 finite numbers, got {action!r}")
        d = self.data
        d.mocap_pos[self._mocap] = np.clip(d.mocap_pos[self._mocap] + 0.01 * a[:3], MOCAP_LOW,
                                           MOCAP_HIGH)
        d.mocap_quat[self._mocap] = [1, 0, 1, 0]
        d.ctrl[:] = [a[3], -a[3]]
        mujoco.mj_step(self.model, d, FRAME_SKIP)
        self.steps += 1
        ok = self.is_success()
        return self.state(), float(ok), ok, self.steps >= self.max_steps, {"success": ok}

    def is_success(self) -> bool:
        return success(self.task, self.model, self.data, self.start_cubes)

    # -- observations ------------------------------------------------------------------------
    @property
    def tcp(self) -> np.ndarray:
        d = self.data
        return (d.site("rightEndEffector").xpos + d.site("leftEndEffector").xpos) / 2.0

    def handle(self, part: str) -> np.ndarray:
        kind, name = HANDLES[part]
        return (self.data.geom(name) if kind == "geom" else self.data.site(name)).xpos.copy()

    def state(self) -> np.ndarray:
        d = self.data
        grip = float(np.linalg.norm(d.body("rightclaw").xpos - d.body("leftclaw").xpos))
        cubes = [d.body(f"{c}_cube") for c in CUBES]
        return np.concatenate([
            self.tcp, [grip], *[b.xpos for b in cubes], *[b.xquat for b in cubes],
            [part_fraction(self.model, d, p) for p in PARTS],
            *[self.handle(p) for p in PARTS]]).astype(np.float64)

    def scene_points(self) -> list[tuple[str, np.ndarray]]:
        """Task-relevant points from the simulator state, `(label, xyz metres)`: each cube's
        centre, each part's handle (button: its cap; lever: its tip) and the drawer's and
        window's bodies (a body -> handle direction is the way the part opens). Distractors
        are listed by name. The state-based stand-in for grounding."""
        d = self.data
        pts = [(f"{c} cube", d.body(f"{c}_cube").xpos.copy()) for c in CUBES]
        pts += [("drawer handle", self.handle("drawer")), ("drawer body",
                                                           d.body("drawer_part").xpos.copy()),
                ("window handle", self.handle("window")), ("button", self.handle("buttonbox")),
                ("lever", self.handle("lever"))]
        if self.layout is not None:
            pts += [(n, d.body(n.replace(" ", "_")).xpos.copy()) for n in DISTRACTORS
                    if n in self.layout.distractors]
        return pts

    def cameras(self, names: tuple[str, ...] = CAMERAS, width: int = 224,
                height: int = 224) -> Cameras:
        return Cameras(self.model, names, width, height)

    def geom_labels(self) -> dict[int, str]:
        """Segmentation ids -> object labels ("red cube", "drawer", ...); unlisted = scene."""
        labels = {}
        for g in range(self.model.ngeom):
            body = self.model.body(self.model.geom_bodyid[g])
            while body.id and body.name not in {f"{p}_part" for p in PARTS} | {
                    f"{c}_cube" for c in CUBES} | {n.replace(" ", "_") for n in DISTRACTORS}:
                body = self.model.body(int(body.parentid[0]))
            if body.id:
                labels[g] = body.name.replace("_part", "").replace("_", " ").replace(
                    "buttonbox", "button box")
        return labels

    def expert(self, seed: int = 0, noise: float = 0.0) -> Any:
        """The scripted expert for this episode (call after `reset`): `.get_action(obs)`."""
        from vls.envs.tabletop.experts import make_expert

        return make_expert(self, noise=noise, seed=seed)

    @property
    def hand_pos(self) -> np.ndarray:
        return self.tcp.copy()

    def close(self) -> None:
        pass
