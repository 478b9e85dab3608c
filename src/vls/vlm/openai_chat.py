"""OpenAI chat completions through the `openai` SDK: OpenAI itself and any compatible server
(vLLM, Ollama, LM Studio, llama.cpp, ...).

The image goes as a data URL content part, `{"type": "image_url", "image_url": {"url":
"data:image/png;base64,..."}}`, after the text. For `openai` the token bound is sent as
`max_completion_tokens` and no temperature (OpenAI's reasoning models refuse both older
fields); for compatible servers as `max_tokens` with temperature 0, which they all accept.
"""

from __future__ import annotations

import base64

from vls.vlm.base import TransientVLMError, VLMConfigError, VLMRequest
from vls.vlm.sdk_errors import translate


class OpenAIChatBackend:
    def __init__(self, model: str, api_key: str, base_url: str | None = None,
                 timeout_s: float = 60.0, compatible: bool = False) -> None:
        try:
            import openai
        except ImportError:
            raise VLMConfigError("the openai backends need the SDK: pip install 'vls[vlm]'"
                                 ) from None
        self._sdk = openai
        self.model, self.base_url, self.timeout_s = model, base_url, timeout_s
        self.compatible = compatible
        self.name = f"openai-compatible:{base_url},{model}" if compatible else f"openai:{model}"
        self.client = openai.OpenAI(api_key=api_key, base_url=base_url, timeout=timeout_s,
                                    max_retries=0)

    def complete(self, request: VLMRequest) -> str:
        content: list[dict] = [{"type": "text", "text": request.user}]
        if request.image is not None:
            data = base64.b64encode(request.image).decode("ascii")
            content.append({"type": "image_url",
                            "image_url": {"url": f"data:image/png;base64,{data}"}})
        messages = [{"role": "system", "content": request.system},
                    {"role": "user", "content": content}]
        extra = ({"max_tokens": request.max_tokens, "temperature": 0.0} if self.compatible
                 else {"max_completion_tokens": request.max_tokens})
        try:
            response = self.client.chat.completions.create(model=self.model, messages=messages,
                                                           **extra)
        except self._sdk.OpenAIError as e:
            raise translate(self._sdk, e, self.name, self.timeout_s) from None
        except (ValueError, KeyError, AttributeError) as e:  # a body that is not the API's JSON
            raise TransientVLMError(f"{self.name}: malformed response: {type(e).__name__}: "
                                    f"{str(e)[:200]}") from None
        choices = getattr(response, "choices", None) or []
        text = choices[0].message.content if choices and choices[0].message else None
        if not isinstance(text, str) or not text.strip():
            raise TransientVLMError(f"{self.name}: the answer has no text")
        return text
