"""The deadline of the reward call in progress.

`call_reward` runs every reward call inside `reward_deadline(config.reward_timeout_s)`. A reward
that can stop itself (the reward-program sandbox checks `current_deadline()` before each tensor
operation and loop iteration) ends with an error at the deadline; any other callable is judged
when it returns: a call that overran raises `RewardError` all the same. Deadlines are
`time.monotonic()` seconds; nested deadlines keep the earlier one.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_DEADLINE: ContextVar[float | None] = ContextVar("vls_reward_deadline", default=None)


@contextmanager
def reward_deadline(seconds: float) -> Iterator[float]:
    """Within the block, `current_deadline()` is at most `seconds` from now; yields it."""
    end = time.monotonic() + seconds
    outer = _DEADLINE.get()
    token = _DEADLINE.set(end if outer is None else min(outer, end))
    try:
        yield end
    finally:
        _DEADLINE.reset(token)


def current_deadline() -> float | None:
    """The monotonic time by which the reward call in progress must end, or None."""
    return _DEADLINE.get()
