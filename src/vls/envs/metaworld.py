"""Meta-World v3 tasks under position shifts, with gymnasium's API.

In distribution (`ood="none"`) a layout is Meta-World's own randomisation (its
`_random_reset_space`); `ood="position"` moves the object outside it: its x is drawn from
`|x| in [lo, hi]` beyond the training range (|x| <= 0.1 m for every task here), its other
coordinates stay in range, and the goal moves by the same offset. The goal space and the random
reset space are widened so that nothing is silently clipped (Meta-World clips goals to
`goal_space` in `step()` otherwise), and the cached observation space is rebuilt. Each layout is a
seeded, reproducible function of (task, ood, seed).

Observations are Meta-World's 39-dim state vector (hand xyz, gripper, object pose x 2 frames,
goal), fully observable. Success is Meta-World's own `info["success"]`; experts are its scripted
policies (`metaworld.policies`).
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box

from vls.envs.rendering import Cameras

OOD_KINDS = ("none", "position")
CAMERAS = ("corner2", "topview")  # two fixed views of the table
UPSIDE_DOWN = ("corner", "corner2", "corner3", "corner4")


@dataclass(frozen=True)
class MetaWorldTask:
    name: str  # our name, e.g. "drawer-open"
    env_name: str  # Meta-World's, e.g. "drawer-open-v3"
    policy: str  # class in metaworld.policies
    group: str  # "articulated" | "movable"
    instructions: tuple[str, ...]
    shift: tuple[float, float]  # OOD |x| range of the object, metres
    has_goal: bool  # whether the random vector carries a goal (obj xyz + goal xyz)
    max_steps: int = 500


TASKS: dict[str, MetaWorldTask] = {t.name: t for t in (
    MetaWorldTask("drawer-open", "drawer-open-v3", "SawyerDrawerOpenV3Policy", "articulated",
                  ("open the drawer", "pull the drawer open", "slide the drawer out"),
                  (0.35, 0.40), False),
    MetaWorldTask("door-open", "door-open-v3", "SawyerDoorOpenV3Policy", "articulated",
                  ("open the door", "swing the door open", "pull the door open"),
                  (0.20, 0.25), False),
    MetaWorldTask("button-press", "button-press-v3", "SawyerButtonPressV3Policy", "articulated",
                  ("press the button", "push the button", "hit the button"), (0.20, 0.30),
                  False),
    MetaWorldTask("window-open", "window-open-v3", "SawyerWindowOpenV3Policy", "articulated",
                  ("slide the window open", "open the window", "slide the window to the right"),
                  (0.20, 0.30), False),
    MetaWorldTask("pick-place", "pick-place-v3", "SawyerPickPlaceV3Policy", "movable",
                  ("pick up the puck and place it at the goal", "put the puck on the target",
                   "move the puck to the goal"), (0.20, 0.30), True),
    MetaWorldTask("push", "push-v3", "SawyerPushV3Policy", "movable",
                  ("push the puck to the goal", "slide the puck to the target",
                   "shove the puck onto the goal"), (0.20, 0.30), True),
    MetaWorldTask("reach", "reach-v3", "SawyerReachV3Policy", "movable",
                  ("reach the goal", "move the gripper to the target", "go to the goal"),
                  (0.20, 0.30), True),
)}


OBJECT_LABELS = {"drawer-open": "drawer handle", "door-open": "door handle",
                 "button-press": "button", "window-open": "window handle", "pick-place": "puck",
                 "push": "puck", "reach": "puck"}


class EnvError(ValueError):
    """An unknown task, perturbation or option."""


def get_task(name: str) -> MetaWorldTask:
    if name not in TASKS:
        raise EnvError(f"unknown metaworld task {name!r}; known: {sorted(TASKS)}")
    return TASKS[name]


def sample_layout(task: MetaWorldTask, space_low: np.ndarray, space_high: np.ndarray, ood: str,
                  seed: int) -> np.ndarray:
    """Meta-World's random vector (object xyz [+ goal xyz]) for (task, ood, seed)."""
    if ood not in OOD_KINDS:
        raise EnvError(f"unknown perturbation {ood!r} for metaworld; known: {OOD_KINDS}")
    rng = np.random.default_rng([seed, sorted(TASKS).index(task.name), OOD_KINDS.index(ood)])
    for _ in range(1000):
        vec = rng.uniform(space_low, space_high)
        if ood == "position":
            x = rng.choice([-1.0, 1.0]) * rng.uniform(*task.shift)
            dx = x - vec[0]
            vec[0] = x
            if task.has_goal:
                vec[3] += dx
        # pick-place's reset never returns when object and goal are within 0.15 m in xy
        if not task.has_goal or np.linalg.norm(vec[:2] - vec[3:5]) >= 0.15:
            return vec
    raise EnvError(f"could not sample a layout for {task.name} ({ood}, seed {seed})")


def _make_raw(task: MetaWorldTask) -> Any:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = ALL_V3_ENVIRONMENTS[task.env_name]()
    env._partially_observable = False  # the goal is part of the observation
    env.__dict__.pop("sawyer_observation_space", None)  # cached with the goal bounds at 0
    env._set_task_called = True
    env._freeze_rand_vec = True
    env.max_path_length = task.max_steps
    return env


class _Quiet:
    """A Meta-World policy without its per-step 'constants may be too high' warning."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def get_action(self, obs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return self.policy.get_action(obs)


class MetaWorldEnv(gym.Env):
    """One Meta-World task; `reset(seed=s)` lays out (task, ood, s) reproducibly."""

    metadata: ClassVar[dict[str, list]] = {"render_modes": []}

    def __init__(self, task: str, ood: str = "none") -> None:
        self.task = get_task(task)
        if ood not in OOD_KINDS:
            raise EnvError(f"unknown perturbation {ood!r} for metaworld; known: {OOD_KINDS}")
        self.ood = ood
        self.env = _make_raw(self.task)
        self._train_low = self.env._random_reset_space.low.copy()
        self._train_high = self.env._random_reset_space.high.copy()
        if ood == "position":
            self._widen()
        self.action_space = Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.observation_space = Box(-np.inf, np.inf, (39,), dtype=np.float64)
        self.layout: np.ndarray | None = None
        self.instruction = self.task.instructions[0]

    def _widen(self) -> None:
        """Widen the reset and goal spaces by the OOD shift, drop the cached obs space."""
        env, reach = self.env, self.task.shift[1] + 0.05
        low, high = env._random_reset_space.low.copy(), env._random_reset_space.high.copy()
        low[0], high[0] = -reach, reach
        if self.task.has_goal:
            low[3], high[3] = -reach - 0.1, reach + 0.1
        env._random_reset_space = Box(low, high, dtype=np.float64)
        g_low, g_high = env.goal_space.low.copy(), env.goal_space.high.copy()
        g_low[0], g_high[0] = min(g_low[0], -reach - 0.1), max(g_high[0], reach + 0.1)
        env.goal_space = Box(g_low, g_high, dtype=np.float64)
        env.__dict__.pop("sawyer_observation_space", None)  # a cached_property

    def in_training_range(self, layout: np.ndarray | None = None) -> bool:
        """Whether the layout's object x lies in Meta-World's own range (default: the current)."""
        vec = self.layout if layout is None else layout
        return bool(self._train_low[0] - 1e-9 <= vec[0] <= self._train_high[0] + 1e-9)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        s = 0 if seed is None else int(seed)
        self.layout = sample_layout(self.task, self._train_low, self._train_high, self.ood, s)
        self.env._last_rand_vec = self.layout.copy()
        obs, _ = self.env.reset()
        self.instruction = self.task.instructions[s % len(self.task.instructions)]
        return obs, {"task": self.task.name, "instruction": self.instruction, "seed": s,
                     "layout": self.layout.tolist(), "ood": self.ood}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, _, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        success = bool(info["success"])
        return obs, float(reward), success, bool(truncated), {**info, "success": success}

    @property
    def max_steps(self) -> int:
        return self.task.max_steps

    def expert(self, seed: int = 0) -> Any:
        """Meta-World's scripted policy for this task: `.get_action(obs) -> [4]` (deterministic;
        `seed` is accepted for the common interface)."""
        policies = importlib.import_module("metaworld.policies")
        return _Quiet(getattr(policies, self.task.policy)())

    def cameras(self, names: tuple[str, ...] = CAMERAS, width: int = 224,
                height: int = 224) -> Cameras:
        """A renderer of this env's cameras (fast settings, corner views turned upright)."""
        return Cameras(self.env.model, names, width, height, upright=UPSIDE_DOWN)

    @property
    def hand_pos(self) -> np.ndarray:
        return self.env.tcp_center.copy()

    def scene_points(self) -> list[tuple[str, np.ndarray]]:
        """Task-relevant points from the simulator state, `(label, xyz metres)`: the task's
        object (a handle, the button or the puck, as the observation carries it) and, for tasks
        with one, the goal."""
        pts = [(OBJECT_LABELS[self.task.name], self.env._get_pos_objects()[:3].copy())]
        if self.task.has_goal:
            pts.append(("goal", np.asarray(self.env._target_pos, dtype=np.float64).copy()))
        return pts

    @property
    def model(self) -> Any:
        return self.env.model

    @property
    def data(self) -> Any:
        return self.env.data

    def close(self) -> None:
        self.env.close()
