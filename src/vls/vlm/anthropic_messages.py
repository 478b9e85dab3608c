"""Anthropic messages through the `anthropic` SDK.

The image goes as a base64 source block before the text, `{"type": "image", "source":
{"type": "base64", "media_type": "image/png", "data": ...}}`; the system text as `system`. No
temperature is sent (the 2.x SDK's `messages.create` has no such parameter). The answer is the
concatenation of the response's text blocks.
"""

from __future__ import annotations

import base64

from vls.vlm.base import TransientVLMError, VLMConfigError, VLMRequest
from vls.vlm.sdk_errors import translate


class AnthropicBackend:
    def __init__(self, model: str, api_key: str, base_url: str | None = None,
                 timeout_s: float = 60.0) -> None:
        try:
            import anthropic
        except ImportError:
            raise VLMConfigError("the anthropic backend needs the SDK: pip install 'vls[vlm]'"
                                 ) from None
        self._sdk = anthropic
        self.model, self.timeout_s = model, timeout_s
        self.name = f"anthropic:{model}"
        self.client = anthropic.Anthropic(api_key=api_key, base_url=base_url, timeout=timeout_s,
                                          max_retries=0)

    def complete(self, request: VLMRequest) -> str:
        content: list[dict] = []
        if request.image is not None:
            content.append({"type": "image", "source": {
                "type": "base64", "media_type": "image/png",
                "data": base64.b64encode(request.image).decode("ascii")}})
        content.append({"type": "text", "text": request.user})
        try:
            response = self.client.messages.create(
                model=self.model, max_tokens=request.max_tokens, system=request.system,
                messages=[{"role": "user", "content": content}])
        except self._sdk.AnthropicError as e:
            raise translate(self._sdk, e, self.name, self.timeout_s) from None
        except (ValueError, KeyError, AttributeError) as e:  # a body that is not the API's JSON
            raise TransientVLMError(f"{self.name}: malformed response: {type(e).__name__}: "
                                    f"{str(e)[:200]}") from None
        text = "".join(getattr(b, "text", "") for b in (getattr(response, "content", None) or [])
                       if getattr(b, "type", None) == "text")
        if not text.strip():
            raise TransientVLMError(f"{self.name}: the answer has no text")
        return text
