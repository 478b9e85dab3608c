"""Vision-language model backends: reward synthesis, stage decisions, cache and replay.

`make_backend("openai:gpt-4o")` -> a backend (`complete(VLMRequest) -> str`);
`synthesize_program(instruction, keypoints, backend, image)` -> (RewardProgram, SynthesisLog);
`VLMStageManager(backend, image_fn)` plugs into the controller. `offline` is the compiler.
"""

from vls.vlm.base import (
    RetryingBackend,
    RetryPolicy,
    TransientVLMError,
    VLMBackend,
    VLMConfigError,
    VLMError,
    VLMRequest,
    VLMUnavailable,
)
from vls.vlm.cache import CachedBackend, ReplayBackend, ReplayMissError, request_key
from vls.vlm.spec import VLMSpec, make_backend, parse_spec
from vls.vlm.stages import VLMStageManager
from vls.vlm.synthesis import SynthesisError, SynthesisLog, synthesize_program

__all__ = [
    "CachedBackend",
    "ReplayBackend",
    "ReplayMissError",
    "RetryPolicy",
    "RetryingBackend",
    "SynthesisError",
    "SynthesisLog",
    "TransientVLMError",
    "VLMBackend",
    "VLMConfigError",
    "VLMError",
    "VLMRequest",
    "VLMSpec",
    "VLMStageManager",
    "VLMUnavailable",
    "make_backend",
    "parse_spec",
    "request_key",
    "synthesize_program",
]
