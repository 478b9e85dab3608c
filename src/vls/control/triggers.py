"""Stage-switching triggers on the stage reward (the paper's Eq. Schmitt), and gripper events.

`SchmittTrigger` keeps state (hysteresis): its output goes high when R > high and low again only
when R < low, and it reports an event only when the output changes (ADVANCE on the way up,
REINFORCE on the way down), so a reward that wanders around either threshold does not chatter.
A stage that goes `patience` chunks without beating its best reward, and has not ended, reports
STALL: below the high threshold (the reward stuck in the band as well as below it), and above it
where the stage waits for a gripper event that does not come (a grasp stage whose reward is
satisfied while the policy never closes: the stage manager holds on ADVANCE there, and before
this watchdog nothing else would ever fire, the reward staying in the hysteresis band).

`ThresholdTrigger` is the `vls-no-schmitt` ablation: the same trigger with its hysteresis band
closed, one threshold (`high`) for both directions. It keeps the Schmitt trigger's event rules
(ADVANCE on the way up, REINFORCE on the way down, STALL after `patience` chunks without a new
best), so the ablation changes one thing. (Emitting REINFORCE on every low chunk, as an
earlier memoryless version did, also retried and escalated lambda on every such chunk: it mixed
hysteresis with escalating guidance.)
"""

from __future__ import annotations

from enum import StrEnum


class Event(StrEnum):
    ADVANCE = "advance"  # the stage's reward rose above its high threshold
    REINFORCE = "reinforce"  # it fell below the low threshold (after having been high)
    STALL = "stall"  # `patience` chunks with no new best (the stage not ended)
    CLOSED = "gripper_closed"  # the executed gripper command went from open to closed
    OPENED = "gripper_opened"
    DROPPED = "dropped"  # the object grasped at CLOSED is no longer at the hand
    REWARD_FAILED = "reward_failed"  # the stage's reward program raised at run time


class SchmittTrigger:
    """Hysteresis on the stage's reward, and STALL after `patience` chunks without a new best.

    A new best is a reward more than `min_gain` over the last best: a stage whose reward
    creeps up by less than that over `patience` chunks stalls as one that does not rise
    (0: any rise counts)."""

    def __init__(self, high: float, low: float, patience: int = 6, min_gain: float = 0.0
                 ) -> None:
        if not 0.0 <= low <= high <= 1.0:
            raise ValueError(f"thresholds need 0 <= low <= high <= 1, got {low}, {high}")
        if patience < 1:
            raise ValueError("patience must be >= 1")
        if not 0.0 <= min_gain < 1.0:
            raise ValueError(f"min_gain must be in [0, 1), got {min_gain!r}")
        self.high, self.low, self.patience, self.min_gain = high, low, patience, min_gain
        self.state = False  # output: high
        self.best = float("-inf")
        self.waiting = 0

    def update(self, reward: float) -> Event | None:
        if not self.state and reward > self.high:
            self.state, self.waiting = True, 0
            self.best = max(self.best, reward)
            return Event.ADVANCE
        if self.state and reward < self.low:
            self.state, self.waiting = False, 0
            self.best = reward
            return Event.REINFORCE
        if reward > self.best + self.min_gain:
            self.best, self.waiting = reward, 0
            return None
        self.waiting += 1
        if self.waiting >= self.patience:
            self.waiting = 0
            return Event.STALL
        return None


class ThresholdTrigger(SchmittTrigger):
    """No hysteresis: one threshold, `high`, both ways (`low` is ignored); the same events."""

    def __init__(self, high: float, low: float, patience: int = 6, min_gain: float = 0.0
                 ) -> None:
        super().__init__(high, high, patience, min_gain)

    def update(self, reward: float) -> Event | None:
        if self.state and reward <= self.high:  # falls back through the one threshold
            self.state, self.waiting, self.best = False, 0, reward
            return Event.REINFORCE
        return super().update(reward)
