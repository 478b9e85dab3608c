"""Reward programs: trajectory decoding, differentiable primitives, the sandbox, the compiler."""

from vls.rewards.decoding import AbsoluteEEF, DeltaEEF, JointSpace, Normalizer, Trajectory
from vls.rewards.program import Keypoint, RewardProgram, Stage, compile_program, parse_program
from vls.rewards.runtime import Limits, SandboxedFunction
from vls.rewards.sandbox import RewardProgramError, check_source

__all__ = [
    "AbsoluteEEF",
    "DeltaEEF",
    "JointSpace",
    "Keypoint",
    "Limits",
    "Normalizer",
    "RewardProgram",
    "RewardProgramError",
    "SandboxedFunction",
    "Stage",
    "Trajectory",
    "check_source",
    "compile_program",
    "parse_program",
]
