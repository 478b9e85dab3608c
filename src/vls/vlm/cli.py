"""What `vls rewards synthesize` does, as a function returning (ok, stdout text, stderr text).

stdout: the validated program JSON; stderr: one line of the synthesis log (calls, repairs,
fallback). Never lets an exception out: every failure becomes a one-line reason.
"""

from __future__ import annotations

import json

from vls.rewards.cli import read_keypoints, suite_frame
from vls.rewards.sandbox import RewardProgramError
from vls.vlm.base import VLMError
from vls.vlm.images import PNG_SIGNATURE
from vls.vlm.spec import make_backend
from vls.vlm.synthesis import SynthesisError, synthesize_program

MAX_IMAGE_BYTES = 20_000_000


def _image(path: str | None) -> bytes | None:
    if path is None:
        return None
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_IMAGE_BYTES + 1)
    except OSError as e:
        raise RewardProgramError(f"{path}: {e.strerror or e}") from None
    if len(data) > MAX_IMAGE_BYTES:
        raise RewardProgramError(f"{path}: larger than {MAX_IMAGE_BYTES} bytes")
    if not data.startswith(PNG_SIGNATURE):
        raise RewardProgramError(f"{path}: not a PNG file")
    return data


def synthesize_to_json(instruction: str, keypoints_path: str, image_path: str | None = None,
                       vlm: str = "offline", cache: str | None = None, horizon: int = 16,
                       timeout_s: float = 60.0, suite: str | None = None
                       ) -> tuple[bool, str, str]:
    try:
        keypoints = read_keypoints(keypoints_path)
        image = _image(image_path)
        backend = make_backend(vlm, cache_dir=cache, timeout_s=timeout_s)
        program, log = synthesize_program(instruction, keypoints, backend, image, horizon,
                                          frame=suite_frame(suite))
        return True, program.to_json(), "synthesis: " + json.dumps(log.to_dict())
    except SynthesisError as e:
        return False, "", f"error: {e}\nsynthesis: {json.dumps(e.log.to_dict())}"
    except (RewardProgramError, VLMError) as e:
        return False, "", f"error: {e}"
    except Exception as e:
        return False, "", f"error: {type(e).__name__}: {e}"
