"""`--vlm SPEC`: which model reasons, parsed and built into a backend.

  offline                              the offline compiler and rules (no model, no backend)
  openai:MODEL                         api.openai.com, or OPENAI_BASE_URL; key OPENAI_API_KEY
  anthropic:MODEL                      api.anthropic.com, or ANTHROPIC_BASE_URL;
                                       key ANTHROPIC_API_KEY
  openai-compatible:BASE_URL,MODEL     any chat-completions server (vLLM, Ollama, LM Studio);
                                       key VLS_VLM_API_KEY if set, else none (local servers
                                       take any key; the SDK is given the placeholder "none")
  replay:DIR                           answers recorded in a cache folder, never a request

A live backend is wrapped in bounded retries (`RetryPolicy`) and, with `cache_dir`, in the
on-disk cache (`CachedBackend`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from vls.vlm.base import RetryingBackend, RetryPolicy, VLMBackend, VLMConfigError
from vls.vlm.cache import CachedBackend, ReplayBackend

KINDS = ("offline", "openai", "anthropic", "openai-compatible", "replay")
KEY_VARIABLES = {"openai": "OPENAI_API_KEY", "anthropic": "ANTHROPIC_API_KEY",
                 "openai-compatible": "VLS_VLM_API_KEY"}
BASE_URL_VARIABLES = {"openai": "OPENAI_BASE_URL", "anthropic": "ANTHROPIC_BASE_URL"}
DEFAULT_RETRY = RetryPolicy(retries=3, backoff_s=1.0, max_backoff_s=20.0)  # waits 1, 2, 4 s
USAGE = ("--vlm offline | openai:MODEL | anthropic:MODEL | openai-compatible:BASE_URL,MODEL | "
         "replay:DIR")


@dataclass(frozen=True)
class VLMSpec:
    kind: str
    model: str | None = None
    base_url: str | None = None
    directory: str | None = None  # replay


def parse_spec(text: str) -> VLMSpec:
    if not isinstance(text, str) or not text.strip():
        raise VLMConfigError(f"empty VLM spec; use {USAGE}")
    text = text.strip()
    if text == "offline":
        return VLMSpec("offline")
    kind, sep, rest = text.partition(":")
    if kind not in KINDS or kind == "offline":
        raise VLMConfigError(f"unknown VLM backend {kind!r} in {text!r}; use {USAGE}")
    rest = rest.strip()
    if not sep or not rest:
        raise VLMConfigError(f"{kind} needs a value after ':' ({text!r}); use {USAGE}")
    if kind == "replay":
        return VLMSpec("replay", directory=rest)
    if kind == "openai-compatible":
        url, comma, model = rest.rpartition(",")
        url, model = url.strip(), model.strip()
        if not comma or not url or not model:
            raise VLMConfigError(f"openai-compatible needs BASE_URL,MODEL (got {rest!r}), e.g. "
                                 "openai-compatible:http://localhost:8000/v1,qwen2-vl")
        if not url.startswith(("http://", "https://")):
            raise VLMConfigError(f"openai-compatible: the base URL must start with http:// or "
                                 f"https:// (got {url!r})")
        return VLMSpec(kind, model=model, base_url=url)
    if "," in rest or any(c.isspace() for c in rest):
        raise VLMConfigError(f"{kind}: {rest!r} is not a model name; use {kind}:MODEL")
    return VLMSpec(kind, model=rest)


def api_key(spec: VLMSpec, env: Mapping[str, str]) -> str:
    var = KEY_VARIABLES[spec.kind]
    key = env.get(var, "").strip()
    if spec.kind == "openai-compatible":
        return key or "none"
    if not key:
        raise VLMConfigError(f"--vlm {spec.kind}:{spec.model} needs an API key: set {var}")
    return key


def make_backend(spec: str | VLMSpec, cache_dir: str | Path | None = None,
                 timeout_s: float = 60.0, retry: RetryPolicy | None = None,
                 env: Mapping[str, str] | None = None) -> VLMBackend | None:
    """The backend for a spec (None for `offline`). Checks the key before any request."""
    spec = parse_spec(spec) if isinstance(spec, str) else spec
    env = os.environ if env is None else env
    if spec.kind == "offline":
        return None
    if spec.kind == "replay":
        return ReplayBackend(spec.directory)
    if not (isinstance(timeout_s, int | float) and timeout_s > 0):
        raise VLMConfigError(f"the request time-out must be > 0 s, got {timeout_s!r}")
    key = api_key(spec, env)
    live: VLMBackend
    if spec.kind == "anthropic":
        from vls.vlm.anthropic_messages import AnthropicBackend

        live = AnthropicBackend(spec.model, key, env.get(BASE_URL_VARIABLES["anthropic"]) or None,
                                timeout_s)
    else:
        from vls.vlm.openai_chat import OpenAIChatBackend

        url = spec.base_url or env.get(BASE_URL_VARIABLES["openai"]) or None
        live = OpenAIChatBackend(spec.model, key, url, timeout_s,
                                 compatible=spec.kind == "openai-compatible")
    backend: VLMBackend = RetryingBackend(live, retry or DEFAULT_RETRY)
    return CachedBackend(backend, cache_dir) if cache_dir is not None else backend
