"""Map the SDKs' exceptions (openai, anthropic: the same hierarchy) onto transient / permanent."""

from __future__ import annotations

from types import ModuleType

from vls.vlm.base import TransientVLMError, VLMConfigError, VLMError

RETRIED_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504, 529})


def translate(sdk: ModuleType, e: Exception, name: str, timeout_s: float) -> VLMError:
    """The VLMError for an SDK exception `e` (`sdk` is the `openai` or `anthropic` module)."""
    if isinstance(e, sdk.APITimeoutError):
        return TransientVLMError(f"{name}: no answer within {timeout_s:g} s")
    if isinstance(e, sdk.APIConnectionError):
        return TransientVLMError(f"{name}: connection failed: {e}")
    if isinstance(e, sdk.APIStatusError):
        status = e.status_code
        text = str(e)[:300]
        if status in RETRIED_STATUS or status >= 500:
            kind = "rate limited" if status == 429 else "server error"
            return TransientVLMError(f"{name}: {kind} (HTTP {status}): {text}")
        if status in (401, 403):
            return VLMConfigError(f"{name}: the API key was rejected (HTTP {status}): {text}")
        return VLMError(f"{name}: request refused (HTTP {status}): {text}")
    if isinstance(e, sdk.APIResponseValidationError):
        return TransientVLMError(f"{name}: malformed response: {str(e)[:300]}")
    return VLMError(f"{name}: {type(e).__name__}: {str(e)[:300]}")
