"""Reward synthesis for a served episode: instruction + keypoint table (+ the robot's image) ->
RewardProgram, by the offline compiler or a VLM backend (`--vlm SPEC`, as `vls eval`).

The backend is built once at start-up (`make_vlm`) and shared by the sessions (the SDK clients
are thread-safe; each request is independent). The image a model sees is the observation's
"image" field, PNG-encoded as it arrives (draw the keypoint ids on it client-side, e.g. with
`vls.grounding.annotate`, as `vls eval` does).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vls.rewards.compiler import compile_instruction
from vls.rewards.program import Keypoint, RewardProgram


class ServeConfigError(ValueError):
    """A server option that cannot work (raised at start-up, before any client connects)."""


def check_vlm(spec: str) -> None:
    from vls.vlm import VLMConfigError, parse_spec

    try:
        parse_spec(spec)
    except VLMConfigError as e:
        raise ServeConfigError(f"--vlm {spec!r}: {e}") from None


def make_vlm(spec: str, cache_dir: str | None = None) -> Any:
    """The backend (None for offline); a missing key is a ServeConfigError naming it."""
    from vls.vlm import VLMConfigError, make_backend

    try:
        return make_backend(spec, cache_dir=cache_dir)
    except VLMConfigError as e:
        raise ServeConfigError(f"--vlm {spec!r}: {e}") from None


def image_png(image: Any) -> bytes | None:
    """The observation's image `[H, W, 3]` uint8 as PNG bytes (None when absent)."""
    if image is None:
        return None
    from vls.serve.protocol import MAX_PIXELS, ProtocolError
    from vls.vlm.images import png_bytes

    if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3
            and image.shape[2] == 3 and 0 < image.shape[0] * image.shape[1] <= MAX_PIXELS):
        raise ProtocolError(f"image must be a uint8 array [H, W, 3] with H * W <= {MAX_PIXELS}")
    return png_bytes(image)


def synthesize_program(backend: Any, instruction: str, table: list[Keypoint], horizon: int,
                       image: bytes | None = None, frame: dict[str, Any] | None = None
                       ) -> tuple[RewardProgram, RewardProgram | None]:
    """`(program, fallback)` for one episode: the model's program (after the sandbox, validator
    and repair rounds; the compiler's if those fail) and the compiler's program as the run-time
    fallback; with no backend the compiler's program and None. `frame`: the compiler's robot
    and direction frame (`Suite.compiler_frame()` of the served suite). Raises CompileError /
    RewardProgramError when no program results (the session then runs unsteered and says so)."""
    frame = frame or {}
    if backend is None:
        return compile_instruction(instruction, table, horizon, **frame), None
    from vls.rewards.sandbox import RewardProgramError
    from vls.vlm import synthesize_program as vlm_program

    program, _ = vlm_program(instruction, table, backend, image, horizon, frame=frame)
    try:
        fallback = compile_instruction(instruction, table, horizon, **frame)
    except RewardProgramError:
        fallback = None
    return program, fallback
