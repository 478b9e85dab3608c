"""The reward-program format: the contract between reasoning (VLM or compiler) and steering.

JSON form:
{
  "task": "lift the red cube",
  "keypoints": [{"id": 0, "label": "red cube", "xyz": [0.1, 0.6, 0.02]}, ...],
  "stages": [
    {"name": "reach", "source": "def reward(traj, kp):\n    return reach(traj, kp[0])\n",
     "advance": 0.8, "reinforce": 0.6, "gripper": "close"},
    ...
  ]
}
A stage's source defines `def reward(traj, kp)` (or `(traj, kp, grip)`): traj is the decoded path
`[B, T + 1, 3]` in metres (index 0 = current position), kp the keypoint tensor `[K, 3]` indexed by
the ids in the table (ids are 0..K-1, in order), grip the gripper command `[B, T]`. It returns
`[B]` in [0, 1], 1 = the stage is satisfied. `advance` / `reinforce` are the Schmitt trigger's high
and low thresholds on that scale; `gripper` is the event the stage ends with ("open", "close" or
null).
"""

from __future__ import annotations

import ast
import functools
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from vls.rewards.contained import check_behaviour
from vls.rewards.decoding import ActionSpace
from vls.rewards.runtime import SandboxedFunction
from vls.rewards.sandbox import RewardProgramError

GRIPPER_EVENTS = (None, "open", "close")


@dataclass(frozen=True)
class Keypoint:
    id: int
    label: str
    xyz: tuple[float, float, float]  # metres, world frame


@dataclass(frozen=True)
class Stage:
    name: str
    source: str
    advance: float = 0.8
    reinforce: float = 0.6
    gripper: str | None = None

    def keypoints_read(self) -> frozenset[int]:
        """The keypoint ids this stage's reward reads by a constant index (`kp[3]`)."""
        return keypoints_read(self.source)


@functools.lru_cache(maxsize=512)
def keypoints_read(source: str) -> frozenset[int]:
    """The ids a reward source reads as `kp[i]`, i a non-negative integer constant, `kp` being
    its function's second parameter; none where the source does not parse (the sandbox
    reports that) or indexes by anything else."""
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):
        return frozenset()
    fns = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    if not fns or len(fns[0].args.args) < 2:
        return frozenset()
    name = fns[0].args.args[1].arg
    return frozenset(
        n.slice.value for n in ast.walk(fns[0])
        if isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name) and n.value.id == name
        and isinstance(n.slice, ast.Constant) and type(n.slice.value) is int
        and n.slice.value >= 0)


@dataclass
class RewardProgram:
    task: str
    keypoints: list[Keypoint]
    stages: list[Stage]
    _compiled: dict[int, SandboxedFunction] = field(default_factory=dict, repr=False,
                                                    compare=False)

    def keypoint_tensor(self) -> Tensor:
        """`[K, 3]` metres, row i = keypoint id i."""
        return torch.tensor([k.xyz for k in self.keypoints], dtype=torch.float32).reshape(-1, 3)

    def stage_function(self, s: int) -> SandboxedFunction:
        if s not in self._compiled:
            self._compiled[s] = SandboxedFunction(self.stages[s].source)
        return self._compiled[s]

    def stage_reward(self, s: int, space: ActionSpace, position: Tensor,
                     keypoints: Tensor | None = None, steps: int | None = None
                     ) -> Callable[[Tensor], Tensor]:
        """The steering reward `chunk [B, T, D] -> [B]` of stage s, decoding chunks from the
        current end-effector `position` [3]; `keypoints` [K, 3] override the table's (tracking).
        `steps`: score only the chunk's first `steps` actions (the ones executed before the
        next chunk is planned); None: all T."""
        fn = self.stage_function(s)
        kp = self.keypoint_tensor() if keypoints is None else keypoints
        if steps is not None and steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")

        def reward(chunk: Tensor) -> Tensor:
            traj = space.decode(chunk if steps is None else chunk[:, :steps], position)
            return fn(traj.positions, kp.to(traj.positions.dtype), traj.gripper)

        return reward

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task,
                "keypoints": [{"id": k.id, "label": k.label, "xyz": list(k.xyz)}
                              for k in self.keypoints],
                "stages": [{"name": s.name, "source": s.source, "advance": s.advance,
                            "reinforce": s.reinforce, "gripper": s.gripper} for s in self.stages]}

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)


def _need(ok: bool, msg: str) -> None:
    if not ok:
        raise RewardProgramError(msg)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and abs(v) < float("inf")


def parse_keypoints(kps: Any) -> list[Keypoint]:
    """A keypoint table: a list of {"id", "label", "xyz"} with ids 0..K-1 in order."""
    _need(isinstance(kps, list) and 0 < len(kps) <= 256, "'keypoints' must be a list of 1-256")
    keypoints = []
    for i, k in enumerate(kps):
        where = f"keypoints[{i}]"
        _need(isinstance(k, dict) and set(k) == {"id", "label", "xyz"},
              f"{where} must have exactly 'id', 'label', 'xyz'")
        _need(k["id"] == i, f"{where}: ids must be 0..K-1 in order (got {k['id']!r})")
        _need(isinstance(k["label"], str), f"{where}: 'label' must be a string")
        xyz = k["xyz"]
        _need(isinstance(xyz, list) and len(xyz) == 3 and all(_number(v) for v in xyz),
              f"{where}: 'xyz' must be 3 finite numbers (metres)")
        keypoints.append(Keypoint(i, k["label"], tuple(float(v) for v in xyz)))
    return keypoints


def parse_program(data: Any) -> RewardProgram:
    """Structure checks of a program mapping (no code is run); RewardProgramError on any fault."""
    _need(isinstance(data, dict), f"a program must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - {"task", "keypoints", "stages"})
    _need(not unknown, f"unknown program field(s) {unknown}")
    task = data.get("task")
    _need(isinstance(task, str) and task.strip() != "", "'task' must be a non-empty string")
    keypoints = parse_keypoints(data.get("keypoints"))
    stages_in = data.get("stages")
    _need(isinstance(stages_in, list) and 0 < len(stages_in) <= 16,
          "'stages' must be a list of 1-16 stages")
    stages = []
    for i, s in enumerate(stages_in):
        where = f"stages[{i}]"
        _need(isinstance(s, dict), f"{where} must be an object")
        extra = sorted(set(s) - {"name", "source", "advance", "reinforce", "gripper"})
        _need(not extra, f"{where}: unknown field(s) {extra}")
        _need(isinstance(s.get("name"), str) and s["name"] != "", f"{where}: 'name' is required")
        _need(isinstance(s.get("source"), str), f"{where}: 'source' (Python text) is required")
        adv, rein = s.get("advance", 0.8), s.get("reinforce", 0.6)
        _need(_number(adv) and _number(rein) and 0 <= rein <= adv <= 1,
              f"{where}: thresholds need 0 <= reinforce <= advance <= 1")
        _need(s.get("gripper") in GRIPPER_EVENTS, f"{where}: 'gripper' must be open, close or null")
        stages.append(Stage(s["name"], s["source"], float(adv), float(rein), s.get("gripper")))
    return RewardProgram(task, keypoints, stages)


def compile_program(text: str | dict, horizon: int = 16, run_checks: bool = True,
                    particles: int = 10) -> RewardProgram:
    """Parse and validate a program (JSON text or mapping): structure, then each stage's source
    statically, then (unless `run_checks` is False) its behaviour in a contained process, at the
    policy's `horizon` and the steering's `particles` as well as on the checker's small batch."""
    if isinstance(text, str):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise RewardProgramError(f"not valid JSON: {e.msg} (line {e.lineno}, "
                                     f"column {e.colno})") from None
    else:
        data = text
    program = parse_program(data)
    kp = program.keypoint_tensor()
    for i, stage in enumerate(program.stages):
        try:
            program.stage_function(i)  # static check and definition
            if run_checks:
                check_behaviour(stage.source, kp, horizon, particles)
        except RewardProgramError as e:
            raise RewardProgramError(f"stage {i} ({stage.name!r}): {e}") from None
    return program
