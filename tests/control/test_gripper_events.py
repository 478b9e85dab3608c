"""`benchmarks/gripper_events.py`: the detector-against-oracle replay runs the controller's own
event logic, so it breaks when that logic's state changes; a synthetic Meta-World episode
(39 numbers a step: hand, fingers' opening, two objects, the previous frame, the goal)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from vls.control.controller import ControllerConfig

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "gripper_events.py"


@pytest.fixture(scope="module")
def ge():
    spec = importlib.util.spec_from_file_location("gripper_events", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _episode(held_opening: float, lifts: bool, steps: int = 60):
    states = np.zeros((steps, 39), np.float32)
    states[:, :3] = (0.0, 0.6, 0.145)  # the hand, 4.5 cm over the fingertips
    states[:, 4:7] = (0.0, 0.6, 0.1)  # the puck, at the fingertips
    states[:, 3] = 1.0
    close_at = 8
    states[close_at:, 3] = np.maximum(held_opening, 1.0 - 0.05 * np.arange(steps - close_at))
    if lifts:
        states[35:, 6] += 0.05
    actions = np.zeros((steps, 4), np.float32)
    actions[:close_at, 3], actions[close_at:, 3] = -1.0, 1.0
    return states, actions


def test_a_close_on_the_puck_is_a_grasp_that_held_and_an_empty_one_is_neither(ge):
    cfg = ControllerConfig(finger_gap=(3,), hold_gap=0.34, grasp_settle=20, drop_distance=0.14)
    tcp = (0.0, 0.0, -0.045)
    assert ge.judge(*_episode(0.45, lifts=True), cfg, tcp=tcp) == [(True, True)]
    assert ge.judge(*_episode(0.28, lifts=False), cfg, tcp=tcp) == [(False, False)]
    # the distance rule takes the empty close for a grasp: the hand is at the keypoint
    assert ge.judge(*_episode(0.28, lifts=False), ControllerConfig(), tcp=tcp) == [(True, False)]
    assert ge.object_positions(_episode(0.45, True)[0]).shape == (60, 2, 3)
