"""The one backend interface: a request (system text, user text, optional PNG) -> response text.

A backend's `name` says which model answers ("openai:gpt-4o", "anthropic:claude-...",
"openai-compatible:http://host:8000/v1,qwen2-vl"); it is part of every cache key. Backends raise
`TransientVLMError` for what may pass on a second try (time-outs, 429, 5xx, dropped connections,
empty answers) and `VLMError` for what will not (a rejected key, a bad request). The SDKs' own
retries are off (max_retries=0): `RetryingBackend` retries with bounded exponential backoff, then
raises `VLMUnavailable`, and the callers fall back to the offline rules.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable


class VLMError(RuntimeError):
    """A model call that failed for good (the message says which backend and why)."""


class VLMConfigError(VLMError, ValueError):
    """A bad `--vlm` spec or a missing API key; raised before any request is sent."""


class TransientVLMError(VLMError):
    """A failure worth retrying: time-out, rate limit (429), server error (5xx), connection
    error, or an empty answer."""


class VLMUnavailable(VLMError):
    """Every attempt of one request failed; the caller falls back."""


@dataclass(frozen=True)
class VLMRequest:
    system: str
    user: str
    image: bytes | None = None  # PNG file bytes (the annotated camera image), or None
    max_tokens: int = 2048
    purpose: str = ""  # "program", "repair", "decision": for logs only, not part of the key

    def image_sha256(self) -> str | None:
        return None if self.image is None else hashlib.sha256(self.image).hexdigest()


@runtime_checkable
class VLMBackend(Protocol):
    name: str

    def complete(self, request: VLMRequest) -> str: ...


@dataclass(frozen=True)
class RetryPolicy:
    retries: int = 3  # extra attempts after the first
    backoff_s: float = 1.0  # the first wait; each further wait doubles ...
    max_backoff_s: float = 20.0  # ... up to this

    def __post_init__(self) -> None:
        if self.retries < 0 or self.backoff_s < 0 or self.max_backoff_s < 0:
            raise VLMConfigError("retries and backoff times must be >= 0")

    def wait_s(self, attempt: int) -> float:
        """Seconds to wait after failed attempt `attempt` (0-based)."""
        return min(self.max_backoff_s, self.backoff_s * 2.0 ** attempt)


class RetryingBackend:
    """Bounded retries of transient failures with exponential backoff; counts attempts."""

    def __init__(self, inner: VLMBackend, policy: RetryPolicy | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.inner, self.policy, self.sleep = inner, policy or RetryPolicy(), sleep
        self.name = inner.name
        self.attempts = 0
        self.failures: list[str] = []

    def complete(self, request: VLMRequest) -> str:
        last = ""
        for attempt in range(self.policy.retries + 1):
            if attempt:
                self.sleep(self.policy.wait_s(attempt - 1))
            self.attempts += 1
            try:
                return self.inner.complete(request)
            except TransientVLMError as e:
                last = str(e)
                self.failures.append(last)
        raise VLMUnavailable(f"{self.name}: {self.policy.retries + 1} attempt(s) failed; "
                             f"last: {last}")
