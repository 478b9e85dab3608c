"""Backends over a real socket with the real SDKs: message formats, images, retries, time-outs,
keys, and the `--vlm` spec parser."""

from __future__ import annotations

import base64
import time

import numpy as np
import pytest

from tests.vlm.conftest import backend_for
from tests.vlm.fake_server import Reply
from vls.vlm import (
    RetryingBackend,
    RetryPolicy,
    TransientVLMError,
    VLMConfigError,
    VLMError,
    VLMRequest,
    VLMUnavailable,
    make_backend,
    parse_spec,
)
from vls.vlm.images import png_bytes

PNG = png_bytes(np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3))


def test_text_round_trip_and_request_shape(server, kind):
    server.push("hello there")
    b = backend_for(server, kind)
    assert b.complete(VLMRequest("be brief", "say hi")) == "hello there"
    route, headers, body = server.requests[0]
    assert route == kind
    if kind == "openai":
        assert body["messages"][0] == {"role": "system", "content": "be brief"}
        assert body["messages"][1]["content"] == [{"type": "text", "text": "say hi"}]
        assert body["model"] == "gpt-test" and "max_completion_tokens" in body
        assert headers["authorization"] == "Bearer sk-test"
    else:
        assert body["system"] == "be brief" and body["model"] == "claude-test"
        assert body["messages"] == [{"role": "user",
                                     "content": [{"type": "text", "text": "say hi"}]}]
        assert body["max_tokens"] == 2048 and "temperature" not in body


def test_images_arrive_as_each_api_expects(server, kind):
    server.push("seen")
    backend_for(server, kind).complete(VLMRequest("s", "look", PNG))
    body = server.requests[0][2]
    content = body["messages"][-1]["content"]
    if kind == "openai":
        (image,) = [c for c in content if c["type"] == "image_url"]
        prefix = "data:image/png;base64,"
        assert image["image_url"]["url"].startswith(prefix)
        assert base64.b64decode(image["image_url"]["url"][len(prefix):]) == PNG
    else:
        assert content[0]["type"] == "image"  # before the text, as Anthropic recommends
        src = content[0]["source"]
        assert src["type"] == "base64" and src["media_type"] == "image/png"
        assert base64.b64decode(src["data"]) == PNG
    assert [c for c in content if c["type"] == "text"] == [{"type": "text", "text": "look"}]


def test_compatible_server_gets_max_tokens_and_no_key_needed(server):
    server.push("ok")
    b = make_backend(f"openai-compatible:{server.url}/v1,qwen", env={})  # no key at all
    assert b.name == f"openai-compatible:{server.url}/v1,qwen"
    assert b.complete(VLMRequest("s", "u", max_tokens=77)) == "ok"
    body = server.requests[0][2]
    assert body["max_tokens"] == 77 and body["temperature"] == 0.0 and body["model"] == "qwen"


@pytest.mark.parametrize("status", [429, 500, 503])
def test_transient_status_is_retried_with_backoff(server, kind, status):
    server.push(Reply(status=status), Reply(status=status), "finally")
    waits = []
    inner = backend_for(server, kind, retry=RetryPolicy(retries=0)).inner
    b = RetryingBackend(inner, RetryPolicy(retries=3, backoff_s=0.01, max_backoff_s=1.0),
                        sleep=waits.append)
    assert b.complete(VLMRequest("s", "u")) == "finally"
    assert len(server.requests) == 3 and b.attempts == 3
    assert waits == [0.01, 0.02]  # exponential
    assert all(str(status) in f for f in b.failures)


def test_retries_are_bounded_then_unavailable(server, kind):
    server.push(*[Reply(status=500)] * 5)
    b = backend_for(server, kind)  # 2 retries
    with pytest.raises(VLMUnavailable, match="3 attempt"):
        b.complete(VLMRequest("s", "u"))
    assert len(server.requests) == 3


def test_slow_answer_times_out_and_is_retried(server, kind):
    server.push(Reply("late", delay_s=1.0), "in time")
    b = backend_for(server, kind, timeout_s=0.3)
    t0 = time.perf_counter()
    assert b.complete(VLMRequest("s", "u")) == "in time"
    assert time.perf_counter() - t0 < 1.0
    assert "no answer within 0.3 s" in b.failures[0]


def test_empty_and_garbled_bodies_are_transient(server, kind):
    server.push(Reply(""), Reply(raw=b"<html>proxy error</html>"), "good")
    b = backend_for(server, kind)
    assert b.complete(VLMRequest("s", "u")) == "good"
    assert len(b.failures) == 2


def test_client_errors_are_not_retried(server, kind):
    server.push(Reply(status=400), "never")
    with pytest.raises(VLMError, match="HTTP 400") as e:
        backend_for(server, kind).complete(VLMRequest("s", "u"))
    assert not isinstance(e.value, TransientVLMError | VLMUnavailable)
    assert len(server.requests) == 1
    server.script.clear()
    server.push(Reply(status=401))
    with pytest.raises(VLMConfigError, match="key was rejected"):
        backend_for(server, kind).complete(VLMRequest("s", "u"))


def test_connection_refused_is_transient():
    b = make_backend("openai-compatible:http://127.0.0.1:9/v1,m", env={},
                     retry=RetryPolicy(retries=1, backoff_s=0.0))
    with pytest.raises(VLMUnavailable, match="connection"):
        b.complete(VLMRequest("s", "u"))


@pytest.mark.parametrize(("spec", "var"), [("openai:gpt-4o", "OPENAI_API_KEY"),
                                           ("anthropic:claude-sonnet-4", "ANTHROPIC_API_KEY")])
def test_missing_key_names_the_variable(spec, var):
    with pytest.raises(VLMConfigError, match=f"set {var}"):
        make_backend(spec, env={})


def test_spec_parser():
    assert parse_spec("offline").kind == "offline"
    assert parse_spec("openai:gpt-4o").model == "gpt-4o"
    s = parse_spec("openai-compatible:http://localhost:8000/v1,Qwen/Qwen2-VL-7B")
    assert (s.base_url, s.model) == ("http://localhost:8000/v1", "Qwen/Qwen2-VL-7B")
    assert parse_spec("replay:runs/x/vlm-cache").directory == "runs/x/vlm-cache"
    assert make_backend("offline") is None
    for bad, msg in [("", "empty"), ("gpt4", "unknown VLM backend"), ("openai:", "needs a value"),
                     ("openai-compatible:http://h/v1", "BASE_URL,MODEL"),
                     ("openai-compatible:localhost:8000,m", "http://"),
                     ("anthropic:a b", "not a model name"), ("replay:/nonexistent/x", None)]:
        with pytest.raises(VLMConfigError, match=msg or "no such folder"):
            make_backend(bad, env={})


def test_png_encoder_round_trip():
    pytest.importorskip("PIL")
    import io

    from PIL import Image

    rgb = np.random.default_rng(0).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(png_bytes(rgb)))), rgb)
    assert png_bytes(rgb) == png_bytes(rgb.copy())
