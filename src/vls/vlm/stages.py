"""`VLMStageManager`: the controller's stage decisions answered by a model.

It implements `vls.control.stages.StageManager`. On each trigger the model gets the task, the
stage list with thresholds, the event, the current stage and reward, the recent decisions, and
the current image (`context.image` if the controller supplies one, else the `image` callable's
PNG), and answers advance / hold / retry / goto k as JSON. A malformed or out-of-range answer is
asked again with the error attached (`attempts` answers in all); a transport failure (retries
spent) or no valid answer gives the offline manager's decision, its reason saying why. The
controller bounds how many times it asks per episode (`ControllerConfig.max_queries`).
"""

from __future__ import annotations

from collections.abc import Callable

from vls.control.stages import Decision, OfflineStageManager, StageContext, StageManager
from vls.control.triggers import Event
from vls.vlm import prompts
from vls.vlm.base import VLMBackend, VLMConfigError, VLMError, VLMRequest
from vls.vlm.cache import ReplayMissError
from vls.vlm.images import as_png
from vls.vlm.schema import ResponseError, parse_decision_response

DECISION_MAX_TOKENS = 512


class VLMStageManager:
    def __init__(self, backend: VLMBackend, image: Callable[[], bytes | None] | None = None,
                 attempts: int = 2, fallback: StageManager | None = None) -> None:
        if attempts < 1:
            raise ValueError("attempts must be >= 1")
        self.backend, self.image, self.attempts = backend, image, attempts
        self.fallback = fallback or OfflineStageManager()
        self.name = f"vlm:{backend.name}"
        self.calls = 0  # requests sent (a cache hit counts)
        self.fallbacks = 0  # decisions the offline rules made instead
        self.errors: list[str] = []

    def _image(self, context: StageContext) -> bytes | None:
        if context.image is not None:
            return as_png(context.image)
        return self.image() if self.image is not None else None

    def decide(self, event: Event, context: StageContext) -> Decision:
        image = self._image(context)
        n = len(context.program.stages)
        first = prompts.decision_user(context.program, context.stage, context.chunk,
                                      event.value, context.reward, context.history,
                                      image is not None)
        user, why = first, ""
        for _ in range(self.attempts):
            self.calls += 1
            request = VLMRequest(prompts.decision_system(), user, image, DECISION_MAX_TOKENS,
                                 "decision")
            try:
                answer = self.backend.complete(request)
            except (ReplayMissError, VLMConfigError):
                raise
            except VLMError as e:
                why = f"model unavailable: {e}"
                break
            try:
                d = parse_decision_response(answer, n)
            except ResponseError as e:
                why = f"invalid answer: {e}"
                user = prompts.repair_user(first, answer, str(e), limit=2000)
                continue
            return Decision(d.action, d.stage, f"vlm: {d.reason}"[:500])
        else:
            why = f"{why} (after {self.attempts} answer(s))"
        self.errors.append(why)
        self.fallbacks += 1
        d = self.fallback.decide(event, context)
        return Decision(d.action, d.stage, f"offline fallback ({why[:300]}): {d.reason}")

    def summary(self) -> dict:
        return {"calls": self.calls, "fallbacks": self.fallbacks}
