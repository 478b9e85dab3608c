"""Stage-switching triggers on the stage reward (the paper's Eq. Schmitt), and gripper events.

`SchmittTrigger` keeps state (hysteresis): its output goes high when R > high and low again only
when R < low, and it reports an event only when the output changes (ADVANCE on the way up,
REINFORCE on the way down), so a reward that wanders around either threshold does not chatter.
A stage that stays low for `patience` chunks without beating its best reward reports STALL.

`ThresholdTrigger` is the memoryless reading of the same equation (the `vls-no-schmitt`
ablation): every chunk above `high` is an ADVANCE, every chunk below `low` a REINFORCE.
"""

from __future__ import annotations

from enum import StrEnum


class Event(StrEnum):
    ADVANCE = "advance"  # the stage's reward rose above its high threshold
    REINFORCE = "reinforce"  # it fell below the low threshold (after having been high)
    STALL = "stall"  # low for `patience` chunks with no new best
    CLOSED = "gripper_closed"  # the executed gripper command went from open to closed
    OPENED = "gripper_opened"
    DROPPED = "dropped"  # the object grasped at CLOSED is no longer at the hand
    REWARD_FAILED = "reward_failed"  # the stage's reward program raised at run time


class SchmittTrigger:
    def __init__(self, high: float, low: float, patience: int = 6) -> None:
        if not 0.0 <= low <= high <= 1.0:
            raise ValueError(f"thresholds need 0 <= low <= high <= 1, got {low}, {high}")
        if patience < 1:
            raise ValueError("patience must be >= 1")
        self.high, self.low, self.patience = high, low, patience
        self.state = False  # output: high
        self.best = float("-inf")
        self.waiting = 0

    def update(self, reward: float) -> Event | None:
        if not self.state and reward > self.high:
            self.state, self.waiting = True, 0
            return Event.ADVANCE
        if self.state and reward < self.low:
            self.state, self.waiting = False, 0
            self.best = reward
            return Event.REINFORCE
        if not self.state and reward < self.low:
            if reward > self.best:
                self.best, self.waiting = reward, 0
            else:
                self.waiting += 1
                if self.waiting >= self.patience:
                    self.waiting = 0
                    return Event.STALL
        return None


class ThresholdTrigger:
    """No hysteresis and no memory: the ablation of the Schmitt trigger."""

    def __init__(self, high: float, low: float, patience: int = 6) -> None:
        self.high, self.low = high, low

    def update(self, reward: float) -> Event | None:
        if reward > self.high:
            return Event.ADVANCE
        if reward < self.low:
            return Event.REINFORCE
        return None
