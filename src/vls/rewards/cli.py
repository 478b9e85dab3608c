"""What `vls rewards check` and `vls rewards compile` do, as functions returning (ok, text).

Neither ever lets an exception out: every failure becomes a one-line reason.
"""

from __future__ import annotations

import json
from pathlib import Path

from vls.rewards.compiler import compile_instruction
from vls.rewards.contained import check_behaviour
from vls.rewards.program import compile_program, parse_keypoints
from vls.rewards.runtime import SandboxedFunction
from vls.rewards.sandbox import RewardProgramError

MAX_FILE_BYTES = 1_000_000
# Keypoints for checking a lone .py reward: a small tabletop scene, metres.
DEFAULT_KEYPOINTS = [[-0.1, 0.6, 0.02], [0.1, 0.6, 0.02], [0.0, 0.7, 0.02], [0.2, 0.55, 0.1]]


def _read(path: str) -> str:
    p = Path(path)
    if not p.exists():
        raise RewardProgramError(f"{path}: no such file")
    if p.is_dir():
        raise RewardProgramError(f"{path}: is a directory")
    with open(p, "rb") as f:  # pipes and process substitutions too
        data = f.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise RewardProgramError(f"{path}: larger than {MAX_FILE_BYTES} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise RewardProgramError(f"{path}: not UTF-8 text") from None


def check_file(path: str, horizon: int = 16) -> tuple[bool, str]:
    try:
        text = _read(path)
        if path.endswith(".py"):
            import torch

            SandboxedFunction(text)
            check_behaviour(text, torch.tensor(DEFAULT_KEYPOINTS), horizon)
            return True, f"{path}: valid reward function"
        program = compile_program(text, horizon=horizon)
        names = ", ".join(s.name for s in program.stages)
        return True, (f"{path}: valid program, {len(program.stages)} stage(s) ({names}), "
                      f"{len(program.keypoints)} keypoint(s), task {program.task!r}")
    except RewardProgramError as e:
        return False, f"{path}: invalid: {e}"
    except Exception as e:  # never a traceback
        return False, f"{path}: invalid: {type(e).__name__}: {e}"


def read_keypoints(path: str) -> list:
    """A keypoint table file: a JSON list, or an object with "keypoints" (as `vls ground`
    writes); RewardProgramError naming what is wrong."""
    try:
        data = json.loads(_read(path))
    except json.JSONDecodeError as e:
        raise RewardProgramError(f"{path}: not valid JSON: {e.msg}") from None
    if isinstance(data, dict) and "keypoints" in data:
        data = data["keypoints"]
    return parse_keypoints(data)


def suite_frame(suite: str | None) -> dict:
    """The compiler's robot and direction frame for `suite` (`Suite.compiler_frame()`); {}
    (Meta-World's, which the tabletop shares) for None."""
    if suite is None:
        return {}
    from vls.envs.suites import get_suite

    return get_suite(suite).compiler_frame()


def compile_to_json(instruction: str, keypoints_path: str, horizon: int = 16,
                    suite: str | None = None) -> tuple[bool, str]:
    """`suite`: the scene's (its frame and robot: LIBERO's front is +x and its Panda grasps
    drawer handles); None: Meta-World's frame."""
    try:
        program = compile_instruction(instruction, read_keypoints(keypoints_path),
                                      horizon=horizon, **suite_frame(suite))
        return True, program.to_json()
    except RewardProgramError as e:
        return False, f"error: {e}"
    except Exception as e:
        return False, f"error: {type(e).__name__}: {e}"
