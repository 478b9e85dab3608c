"""Stage managers: what to do when a trigger fires.

The controller asks `decide(event, context)` and applies the `Decision`. The offline manager
encodes the rules below; a VLM manager answers the same question from the stage history and
the current image, behind the same interface, and the controller bounds how often it is asked.

Offline rules (stage s of S, `gripper` the event the stage ends with):
  ADVANCE     a stage that ends with a gripper event holds (the hand is where the policy's own
              grasp or release must happen: the adaptive strength lets the policy take over);
              any other stage goes to s + 1; the last stage holds (the program is complete).
  CLOSED      ends a "close" stage (-> s + 1); elsewhere ignored.
  OPENED      ends an "open" stage (-> s + 1); elsewhere it is a release of what was grasped
              too early, handled as DROPPED.
  DROPPED     back to the last "close" stage at or before s (re-grasp).
  REINFORCE / STALL  retry the stage with stronger guidance.
  REWARD_FAILED      skip to s + 1 (or hold unguided at the last stage).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

from vls.control.triggers import Event
from vls.rewards.program import RewardProgram

Action = Literal["advance", "hold", "retry", "goto"]


@dataclass(frozen=True)
class Decision:
    action: Action
    stage: int | None = None  # for "goto"
    reason: str = ""


@dataclass
class StageContext:
    """What a manager may look at: the program, the current stage, the history of
    `(chunk, stage, event, decision)` and the latest rewards."""

    program: RewardProgram
    stage: int
    chunk: int
    reward: float
    history: list[dict] = field(default_factory=list)
    image: object | None = None  # the current camera image, for VLM managers


@runtime_checkable
class StageManager(Protocol):
    name: str

    def decide(self, event: Event, context: StageContext) -> Decision: ...


class OfflineStageManager:
    name = "offline"

    def decide(self, event: Event, context: StageContext) -> Decision:
        stages, s = context.program.stages, context.stage
        last = s == len(stages) - 1
        grip = stages[s].gripper
        if event is Event.ADVANCE:
            if grip is not None:
                return Decision("hold", reason=f"stage ends when the gripper {grip}s")
            if last:
                return Decision("hold", reason="last stage satisfied")
            return Decision("advance", reason="reward above the high threshold")
        if event in (Event.CLOSED, Event.OPENED):
            want = "close" if event is Event.CLOSED else "open"
            if grip == want and not last:
                return Decision("advance", reason=f"gripper {want}d")
            if event is Event.CLOSED or grip == "open":
                return Decision("hold", reason=f"gripper {want}d outside a {want} stage")
            event = Event.DROPPED  # released what was grasped before an "open" stage
        if event is Event.DROPPED:
            grasp = [i for i in range(s + 1) if stages[i].gripper == "close"]
            if grasp:
                return Decision("goto", grasp[-1], reason="object dropped: grasp again")
            return Decision("hold", reason="dropped, but no grasp stage to return to")
        if event in (Event.REINFORCE, Event.STALL):
            return Decision("retry", reason=f"{event.value}: stronger guidance")
        if event is Event.REWARD_FAILED:
            return Decision("hold" if last else "advance", reason="reward program failed")
        return Decision("hold", reason=f"unhandled event {event}")
