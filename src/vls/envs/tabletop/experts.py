"""Scripted experts for the tabletop tasks: waypoint state machines on privileged state.

Each expert is a list of phases (target point for the tool centre, gripper command, exit test);
the action is a proportional step towards the target, clipped to [-1, 1], plus optional Gaussian
noise (so demonstrations vary) and a random hesitation of the approach height.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vls.envs.tabletop.tasks import TabletopTask

GAIN = 12.0
OPEN, CLOSE = -1.0, 1.0


@dataclass
class Phase:
    target: Callable[[], np.ndarray]
    grip: float
    done: Callable[[np.ndarray, np.ndarray], bool]  # (tcp, target) -> leave the phase
    limit: int = 80  # steps at most in this phase


def near(tol: float) -> Callable[[np.ndarray, np.ndarray], bool]:
    return lambda tcp, target: bool(np.linalg.norm(tcp - target) < tol)


class Expert:
    def __init__(self, env, phases: list[Phase], noise: float, seed: int) -> None:
        self.env, self.phases, self.noise = env, phases, noise
        self.rng = np.random.default_rng(seed)
        self.i, self.t = 0, 0

    def get_action(self, obs: np.ndarray | None = None) -> np.ndarray:
        tcp = self.env.tcp
        while True:
            ph = self.phases[self.i]
            target = ph.target()
            if self.i < len(self.phases) - 1 and (ph.done(tcp, target) or self.t >= ph.limit):
                self.i, self.t = self.i + 1, 0
                continue
            break
        self.t += 1
        move = np.clip(GAIN * (target - tcp), -1.0, 1.0)
        a = np.append(move, ph.grip)
        if self.noise:
            a[:3] += self.noise * self.rng.standard_normal(3)
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def _hold(n: int) -> Callable[[np.ndarray, np.ndarray], bool]:
    count = {"n": 0}

    def done(tcp: np.ndarray, target: np.ndarray) -> bool:
        count["n"] += 1
        return count["n"] >= n

    return done


def make_expert(env, noise: float = 0.0, seed: int = 0) -> Expert:
    task: TabletopTask = env.task
    rng = np.random.default_rng(seed + 7919)
    lift = float(rng.uniform(0.08, 0.12))  # approach height varies between demonstrations
    e = env
    if task.cube is not None:
        body = e.data.body(f"{task.cube}_cube")
        start = np.array(e.start_cubes[task.cube])
        if task.motion == "lift":
            phases = [
                Phase(lambda: body.xpos + [0, 0, lift], OPEN, near(0.015)),
                Phase(lambda: body.xpos + [0, 0, 0.0], OPEN, near(0.008)),
                Phase(lambda: body.xpos + [0, 0, 0.0], CLOSE, _hold(12)),
                Phase(lambda: start + [0, 0, 0.15], CLOSE, near(0.01), limit=200),
            ]
        else:
            side = 1.0 if task.motion == "left" else -1.0  # start on the far side
            phases = [
                Phase(lambda: body.xpos + [side * 0.07, 0, lift], CLOSE, near(0.015)),
                Phase(lambda: body.xpos + [side * 0.07, 0, 0.005], CLOSE, near(0.01)),
                Phase(lambda: np.array([start[0] - side * 0.14, body.xpos[1], 0.02]), CLOSE,
                      near(0.01), limit=200),
            ]
        return Expert(env, phases, noise, seed)
    h = lambda: e.handle(task.part)  # noqa: E731
    if task.part == "drawer":
        # The handle geom's origin lies 3.6 cm behind its bar (and 2.4 cm before the front).
        bar = e.handle("drawer") + [0, -0.036, 0]  # where the bar is at reset
        if task.goal > task.start:  # open: straddle the bar with open pads, grip, pull to -y
            phases = [
                Phase(lambda: bar + [0, 0, lift], OPEN, near(0.012)),
                Phase(lambda: bar + [0, 0, -0.005], OPEN, near(0.008)),
                Phase(lambda: bar + [0, 0, -0.005], CLOSE, _hold(10)),
                Phase(lambda: bar + [0, -0.15, -0.005], CLOSE, near(0.01), limit=200),
            ]
        else:  # close: a fist in front of the bar pushes it towards +y
            phases = [
                Phase(lambda: bar + [0, -0.035, lift], CLOSE, near(0.012)),
                Phase(lambda: bar + [0, -0.035, 0.0], CLOSE, near(0.008)),
                Phase(lambda: bar + [0, 0.2, 0.0], CLOSE, near(0.01), limit=200),
            ]
    elif task.part == "window":
        right = task.goal > task.start
        side = -1.0 if right else 1.0  # push from the handle's far side
        phases = [
            Phase(lambda: h() + [side * 0.05, -0.02, lift], CLOSE, near(0.015)),
            Phase(lambda: h() + [side * 0.05, -0.02, 0.0], CLOSE, near(0.01)),
            Phase(lambda: h() + [-side * 0.25, -0.02, 0.0], CLOSE, near(0.01), limit=200),
        ]
    elif task.part == "buttonbox":
        phases = [
            Phase(lambda: h() + [0, -0.08, 0.0], CLOSE, near(0.01)),
            Phase(lambda: h() + [0, 0.08, 0.0], CLOSE, near(0.005), limit=200),
        ]
    else:  # lever: a fist pushes the handle's tip along its arc about the hinge
        hinge = e.data.body("lever_link1")
        down = task.goal > task.start
        qadr = e.model.jnt_qposadr[e.model.joint("lever_hinge").id]

        def sweep(ahead: float) -> np.ndarray:
            """A point `ahead` rad further along the arc, 4 cm behind the tip (tip radius 3 cm)."""
            q = float(e.data.qpos[qadr])
            ang = q + ahead if down else q - ahead
            tip = hinge.xpos + 0.2 * np.array([0.0, -np.cos(ang), -np.sin(ang)])
            tangent = np.array([0.0, np.sin(ang), -np.cos(ang)]) * (1.0 if down else -1.0)
            return tip - 0.045 * tangent

        if down:  # from above the horizontal handle, press it round and down
            phases = [
                Phase(lambda: h() + [0, 0, lift], CLOSE, near(0.015)),
                Phase(lambda: sweep(0.0), CLOSE, near(0.01)),
                Phase(lambda: sweep(0.5), CLOSE, near(0.003), limit=200),
            ]
        else:  # high over the hanging handle to its far side, down, then round towards the robot
            phases = [
                Phase(lambda: h() + [0, 0.055, 0.35], CLOSE, near(0.02)),
                Phase(lambda: sweep(0.0), CLOSE, near(0.01)),
                Phase(lambda: sweep(0.5), CLOSE, near(0.003), limit=200),
            ]
    return Expert(env, phases, noise, seed)
