"""The benchmark suites by name: their tasks, perturbations and environment constructors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

SUITES = ("tabletop", "metaworld", "libero-spatial", "libero-object", "libero-goal", "libero-10")


@dataclass(frozen=True)
class Suite:
    name: str
    tasks: dict[str, Any]  # name -> task (with .group and .instructions)
    ood_kinds: tuple[str, ...]
    make_env: Callable[[str, str], Any]  # (task, ood) -> env
    # The arm: each action moves the mocap target by step_m * a[:3] (clipped to its bounds), and
    # the hand follows with `eef_gain` of that on average (least-squares fit on 12 expert
    # episodes of 60 steps, vls.rewards.decoding.fit_gain, 2026-12-14). Rewards see the tool
    # centre (between the fingertips): tcp = state[:3] + tcp_offset, and `workspace` is where
    # the tcp can go (the mocap bounds moved by the tcp's offset below the mocap), metres.
    step_m: float = 0.01
    eef_gain: float = 1.0
    workspace: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # the controller's gripper events (vls.control.controller.ControllerConfig): the state's
    # finger joints, and how near the hand a held keypoint is (None: the controller's default)
    finger_gap: tuple[int, ...] | None = None
    grasp_distance: float | None = None
    # steps a close is held before it is judged (ControllerConfig.grasp_settle; None: 8)
    grasp_settle: int | None = None
    drop_distance: float | None = None
    hold_gap: float | None = None
    # the guidance strength's ceiling (ControllerConfig.lambda_max; None: the default, 20)
    lambda_max: float | None = None
    # its multiple in the stages that move what the hand holds (ControllerConfig.move_gain;
    # None: 1, one ceiling for every stage)
    move_gain: float | None = None
    # the floor of R_base in the adaptive schedule (ControllerConfig.base_floor; None: 0.15)
    base_floor: float | None = None
    # chunks without a new best before a stage is retried with stronger guidance
    # (ControllerConfig.patience; None: 6)
    patience: int | None = None
    # the least rise of a stage's reward that counts as a new best for that
    # (ControllerConfig.min_progress; None: 0, any rise)
    min_progress: float | None = None
    # the steering's gradient normalisation (SteeringConfig.grad_norm; None: the preset's)
    grad_norm: str | None = None
    # the gripper channel's guidance gain (SteeringConfig.grip_gain; None: the preset's, 1)
    grip_gain: float | None = None
    # the rewards score a chunk's first reward_steps actions (ControllerConfig.reward_steps;
    # None: the whole chunk)
    reward_steps: int | None = None
    # the fingers' closing direction in the world's xy plane at the arm's start pose (the
    # robot's own kinematics; the compiler's rim grasps: compile_instruction(closing_axis=))
    closing_axis: tuple[float, float] | None = None
    # the scene's frame for direction words (vls.rewards.compiler.directions): the xy direction
    # its front faces, towards the main camera ("the front of the stove", "left", "right" as the
    # views show them), and the robot's forward direction, away from its base ("forward",
    # "toward"); None: Meta-World's (front -y, ahead +y)
    front: tuple[float, float] | None = None
    ahead: tuple[float, float] | None = None
    # the robot opens a drawer by closing its fingers round the handle (the compiler's
    # grasp_handles); False: by hooking it with the fingers open
    grasp_handles: bool = False
    # ... and hooks a drawer's handle at its front bar, the farthest grounded point along the
    # pull, coming along the pull (the compiler's hook_front); False: at the handle's grounded
    # centre (the tabletop's handle, hooked from behind its centre)
    hook_front: bool = False
    # how far (metres) the finger pads reach under the tool centre (the compiler's pad_below:
    # a flat object's grasp shuts only where the pads close on its side); None: not modelled
    pad_below: float | None = None

    def compiler_frame(self) -> dict[str, Any]:
        """The suite's keyword arguments for `compile_instruction`: its robot and its frame."""
        return {"closing_axis": self.closing_axis, "front": self.front, "ahead": self.ahead,
                "grasp_handles": self.grasp_handles, "hook_front": self.hook_front,
                "pad_below": self.pad_below}


def get_suite(name: str) -> Suite:
    if name == "tabletop":
        from vls.envs.tabletop.env import MOCAP_HIGH, MOCAP_LOW, TabletopEnv
        from vls.envs.tabletop.layouts import OOD_KINDS
        from vls.envs.tabletop.tasks import TASKS

        below = np.array([0.0, 0.0, -0.048])  # the tcp hangs 4.8 cm below the mocap (measured)
        return Suite(name, TASKS, OOD_KINDS, TabletopEnv, eef_gain=0.83,
                     workspace=(tuple((MOCAP_LOW + below).tolist()),
                                tuple((MOCAP_HIGH + below).tolist())))
    if name == "metaworld":
        from vls.envs.metaworld import OOD_KINDS, TASKS, MetaWorldEnv

        # state[:3] is the hand, 4.5 cm above the tcp (measured); bounds: Sawyer's mocap_low /
        # high, the floor where the tcp stops when pressed down (3.3 cm, measured).
        # Grasps from the gripper's own signal: state[3] is the fingers' distance apart over
        # 0.1 m. The scripted experts' closes on the puck (pick-place, push, seeds 1000-1001)
        # hold it at 0.386-0.47; an empty close shuts to 0.26-0.30 (2026-12-18): hold_gap
        # 0.34. The fingers close at a speed set by the effort: an empty close passes 0.34
        # after 13 steps at full effort and after 20 at 0.6 (0.315), so a close is judged after
        # 20 (on dev seeds 1000-1011, pick-place and push: 17/24 at 20, 14/24 at 14, 11/24
        # with the distance rule before). The grounded puck's keypoint, half hidden by the
        # fingers, strays 5-10 cm from the hand that holds it, and the 8 cm rule saw it dropped
        # after each of the ten grasps of dev seed 1000's pick-place: drop_distance 0.14, as
        # on LIBERO; the fingers say the rest.
        # The rewards score the 8 actions a chunk executes (reward_steps, as on LIBERO): scored
        # on all 16, door-open's reach advanced on a chunk whose end was at the handle while
        # its executed half left the hand 4 cm short and 5 cm over it (dev seed 1000)
        return Suite(name, TASKS, OOD_KINDS, MetaWorldEnv, eef_gain=0.72,
                     workspace=((-0.5, 0.4, 0.033), (0.5, 1.0, 0.455)),
                     tcp_offset=(0.0, 0.0, -0.045), hook_front=True,
                     finger_gap=(3,), hold_gap=0.34, grasp_settle=20, drop_distance=0.14,
                     reward_steps=8)
    if name.startswith("libero-") and name in SUITES:
        from functools import partial

        from vls.envs.libero.tasks import OOD_KINDS as LIBERO_OOD
        from vls.envs.libero.tasks import suite_tasks

        # OSC_POSE: a[:3] moves the controller's target by 0.05 m per unit, re-based on the
        # current pose each step; the grip site (state[:3], the tcp) covers 0.22 of it per step
        # (least squares on 12 expert episodes of 60 steps over spatial, object and goal,
        # per episode 0.20-0.24, R^2 0.87: vls.envs.libero.calibration, 2026-12-15)
        # the Panda's finger joints are state[7:9]; it takes a bowl by the rim, its tcp 4.4-6.8
        # cm from the bowl's centre at the close (40 expert grasps, 2026-12-15). Fingers held
        # apart by something: at least 3.7 mm at the judged close in 723 demonstrated grasps,
        # an empty close at most 3.1 mm (benchmarks/gripper_events.py, 2026-12-15): hold_gap
        # 3.5 mm (the controller's default, 8 mm, missed 27 % of the spatial grasps).
        # Steering, tuned on dev seeds 1020-1021 (traces, 2026-12-15; BENCHMARKS.md): at the
        # default lambda_max 20 (first chunk 10) the guided x0 overshoots, the hand rises 7-21 cm
        # over a rim the unguided policy reaches, and the reward falls (0.60 -> 0.29 at lambda 40);
        # 2-4 is best there. One RMS over the whole chunk leaves the gripper's share of the
        # gradient too small to ever start a close against the prior: "unit-dim" scales each
        # action dimension's gradient to unit RMS (zero stays zero), and the first grasps came.
        # Rewards score the 8 actions a chunk runs (the policies' n_action_steps): scored on
        # the chunk's end, the executed half dawdled in the bowl's middle for 17 chunks while
        # each replanned chunk ended on the rim (dev seed 1021 trace, 2026-12-16).
        # R_base is floored at 0.5: a stage's first chunk far from its object scores ~0.13, and
        # the paper's schedule then fell to lambda 0.14 at 0.75 while the hand, 7 cm from the
        # bowl, had yet to find its rim; it went into the bowl's middle and never grasped (dev
        # seed 1022). With 0.5, lambda stays within 2.3-5.8 for rewards of 0.9-0.3.
        # After a close the policy's chunks shut the fingers for 4-5 actions and open them for
        # the rest (its demonstrations open with a bowl low in the hand: the release), and the
        # lift stage saw "gripper opened" after every grasp (dev seed 1021-1022 traces; no-prior
        # holds them shut): grip_gain 3 triples the gripper channel's guidance, and the close
        # held. The policy then held the bowl still for 20 chunks at lambda ~5 (it lifted at 12,
        # which overshot the carry 20 cm past the plate): patience 3 (of 27 chunks an episode
        # has) escalates a stage that makes no progress sooner.
        # At the start pose the fingers close along world y (the left-right finger vector
        # (0.0005, -1.0), 2026-12-16): a bowl is held by the rim at +-y of its centre.
        # The LIBERO suites steer at lambda_max 16. Dev seeds, all ten tasks, vls at 8
        # against 16 (BENCHMARKS, sessions 33-35): object `task` 17/50 and 35/50 (23 pairs
        # won, 5 lost), `position` 37/50 and 41/50 (9 / 5), seeds 1020-1024; spatial `task`
        # 19/50 and 28/50 (15 / 6), `position` 25/50 and 29/50 (10 / 6), seeds 1020-1024;
        # goal `position` 45/100 and 61/100 (27 / 11), seeds 1020-1029 (at 1020-1024 alone
        # 26/50 and 28/50, level, so the next five seeds were run before it was taken).
        return Suite(name, suite_tasks(name), LIBERO_OOD, partial(_libero_env, name),
                     step_m=0.05, eef_gain=0.22, finger_gap=(7, 8), grasp_distance=0.09,
                     drop_distance=0.14, hold_gap=0.0035, grad_norm="unit-dim",
                     lambda_max=16.0,
                     reward_steps=8, closing_axis=(0.0, 1.0), base_floor=0.5,
                     grip_gain=3.0, patience=3,
                     # the robot's base at x = -0.66 faces +x; the agentview camera stands
                     # at x = +0.66 and looks back at it, so the views' front is +x too
                     front=(1.0, 0.0), ahead=(1.0, 0.0),
                     # a cabinet drawer's handle is a bar the Panda's fingers close round
                     grasp_handles=True,
                     # robosuite's Panda: its finger pads span 4 mm under the grip site to
                     # 12 mm over it (the pad geoms in the site's frame)
                     pad_below=0.004)
    raise ValueError(f"unknown suite {name!r}; known: {SUITES}")


def _libero_env(suite: str, task: str, ood: str = "none"):
    """A picklable (suite, task, ood) -> LiberoEnv (for worker processes)."""
    from vls.envs.libero.env import LiberoEnv

    return LiberoEnv(suite, task, ood)
