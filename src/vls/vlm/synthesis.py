"""Reward synthesis: instruction + keypoint table (+ image) -> a validated RewardProgram.

A model's answer is parsed against the response schema, assembled into a program with the
given task and keypoint table, and compiled with the sandbox, the static validator and the
behavioural checks (`compile_program(..., run_checks=True)`). A rejection goes back to the
model with the error, for at most `repairs` rounds. Then, in this order, the fallback takes
over: the `previous` valid program if the caller has one, else the offline compiler's; if
neither exists `SynthesisError` is raised (with the log), and the caller runs unsteered.
A transport failure (every retry spent) skips the remaining rounds and falls back at once.
`ReplayMissError` and `VLMConfigError` (bad spec, rejected key) are not fallen back on: they
propagate, since every later request would fail the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from vls.rewards.compiler import compile_instruction
from vls.rewards.program import Keypoint, RewardProgram, compile_program
from vls.rewards.sandbox import RewardProgramError
from vls.vlm import prompts
from vls.vlm.base import VLMBackend, VLMConfigError, VLMError, VLMRequest
from vls.vlm.cache import ReplayMissError
from vls.vlm.schema import ResponseError, parse_program_response

MAX_REPAIRS = 2
PROGRAM_MAX_TOKENS = 4096


@dataclass
class SynthesisLog:
    backend: str
    calls: int = 0  # requests made to the backend (first + repairs; a cache hit counts)
    repairs: int = 0  # of them, repair rounds
    errors: list[str] = field(default_factory=list)  # why each answer was rejected
    fallback: str | None = None  # None: the model's program is used; else which and why

    def to_dict(self) -> dict:
        return asdict(self)


class SynthesisError(RewardProgramError):
    """No program at all: the model's failed and no fallback compiled; `log` says why."""

    def __init__(self, message: str, log: SynthesisLog | None = None) -> None:
        super().__init__(message)
        self.log = log or SynthesisLog("unknown")


def offline_program(instruction: str, keypoints: Sequence[Keypoint], horizon: int = 16,
                    frame: dict[str, Any] | None = None) -> RewardProgram:
    """The offline compiler's program; `frame`: its robot and direction frame
    (`Suite.compiler_frame()`), None: Meta-World's."""
    return compile_instruction(instruction, keypoints, horizon, **(frame or {}))


def _assemble(instruction: str, keypoints: Sequence[Keypoint], stages: list[dict],
              horizon: int, particles: int) -> RewardProgram:
    data = {"task": instruction.strip(),
            "keypoints": [{"id": k.id, "label": k.label, "xyz": list(k.xyz)} for k in keypoints],
            "stages": stages}
    return compile_program(data, horizon=horizon, run_checks=True, particles=particles)


def synthesize_program(instruction: str, keypoints: Sequence[Keypoint],
                       backend: VLMBackend | None, image: bytes | None = None,
                       horizon: int = 16, repairs: int = MAX_REPAIRS,
                       previous: RewardProgram | None = None, particles: int = 10,
                       frame: dict[str, Any] | None = None
                       ) -> tuple[RewardProgram, SynthesisLog]:
    """The program and its log. `backend` None: the offline compiler alone (calls = 0).
    `image`: PNG bytes of the (annotated) camera image, sent with every request. The model's
    program is checked at the policy's `horizon` and the steering's `particles`. `frame`: the
    suite's `compiler_frame()` for the offline compiler, alone or as the fallback (without
    it, a LIBERO scene's fallback read "front" in Meta-World's frame and hooked drawers the
    Panda grasps)."""
    if not isinstance(instruction, str) or not instruction.strip():
        raise RewardProgramError("the instruction is empty")
    if not keypoints:
        raise RewardProgramError("the keypoint table is empty")
    if backend is None:
        return offline_program(instruction, keypoints, horizon, frame), SynthesisLog("offline")
    log = SynthesisLog(backend.name)
    system = prompts.program_system()
    first = prompts.program_user(instruction, keypoints, image is not None)
    user, why = first, ""
    for round_ in range(repairs + 1):
        request = VLMRequest(system, user, image, PROGRAM_MAX_TOKENS,
                             "repair" if round_ else "program")
        log.calls += 1
        log.repairs += bool(round_)
        try:
            answer = backend.complete(request)
        except (ReplayMissError, VLMConfigError):
            raise
        except VLMError as e:
            why = f"the model could not be reached: {e}"
            log.errors.append(why)
            break
        try:
            return _assemble(instruction, keypoints, parse_program_response(answer),
                             horizon, particles), log
        except (ResponseError, RewardProgramError) as e:
            why = str(e)
            log.errors.append(why)
            user = prompts.repair_user(first, answer, why)
    else:
        why = f"no valid program after {repairs} repair round(s); last error: {why}"
    return _fall_back(instruction, keypoints, horizon, previous, log, why, frame), log


def _fall_back(instruction: str, keypoints: Sequence[Keypoint], horizon: int,
               previous: RewardProgram | None, log: SynthesisLog, why: str,
               frame: dict[str, Any] | None = None) -> RewardProgram:
    if previous is not None:
        log.fallback = f"previous program ({why})"
        return previous
    try:
        program = offline_program(instruction, keypoints, horizon, frame)
    except RewardProgramError as e:
        log.fallback = f"none ({why}; the offline compiler failed too: {e})"
        raise SynthesisError(f"no reward program: {why}; offline compiler: {e}", log) from None
    log.fallback = f"offline compiler ({why})"
    return program
