"""The content-addressed cache and replay: a hit sends nothing, replay never sends, a request
that was never recorded is a clear error, recorded failures replay as failures."""

from __future__ import annotations

import json

import pytest

from tests.vlm.conftest import GOOD, KEYPOINTS, backend_for
from tests.vlm.fake_server import Reply
from vls.vlm import (
    ReplayMissError,
    VLMRequest,
    VLMUnavailable,
    make_backend,
    request_key,
    synthesize_program,
)

REQ = VLMRequest("system", "user", b"\x89PNG\r\n\x1a\nimage-1")


def test_key_covers_backend_texts_image_and_limit():
    base = request_key("openai:a", REQ)
    assert base == request_key("openai:a", VLMRequest("system", "user", REQ.image,
                                                      purpose="other"))
    for name, req in [("openai:b", REQ), ("anthropic:a", REQ),
                      ("openai:a", VLMRequest("system!", "user", REQ.image)),
                      ("openai:a", VLMRequest("system", "user!", REQ.image)),
                      ("openai:a", VLMRequest("system", "user", REQ.image + b"x")),
                      ("openai:a", VLMRequest("system", "user", None)),
                      ("openai:a", VLMRequest("system", "user", REQ.image, max_tokens=1))]:
        assert request_key(name, req) != base


def test_cache_hit_makes_no_request(server, tmp_path, kind):
    server.push("first answer", "second answer")
    b = backend_for(server, kind, cache_dir=tmp_path)
    assert b.complete(REQ) == "first answer"
    assert b.complete(REQ) == "first answer" and len(server.requests) == 1
    again = backend_for(server, kind, cache_dir=tmp_path)  # a new process, same folder
    assert again.complete(REQ) == "first answer" and len(server.requests) == 1
    assert again.hits == 1 and again.misses == 0
    assert again.complete(VLMRequest("system", "other")) == "second answer"
    assert len(server.requests) == 2
    (entry,) = [json.loads(p.read_text()) for p in tmp_path.glob("*/*.json")
                if p.name != "backend.json" and "first" in p.read_text()]
    assert entry["key"] == request_key(b.name, REQ) and entry["backend"] == b.name
    assert entry["request"]["image_sha256"] == REQ.image_sha256()


def test_replay_serves_recorded_answers_without_a_request(server, tmp_path):
    server.push(GOOD)
    live, log = synthesize_program("lift the red cube", KEYPOINTS,
                                   backend_for(server, cache_dir=tmp_path))
    server.close()  # replay must not need the server
    replayed, log2 = synthesize_program("lift the red cube", KEYPOINTS,
                                        make_backend(f"replay:{tmp_path}"))
    assert replayed.to_dict() == live.to_dict() and log2.calls == log.calls == 1
    assert make_backend(f"replay:{tmp_path}").name == "openai:gpt-test"


def test_replay_of_an_unrecorded_request_is_a_clear_error(server, tmp_path):
    server.push("x")
    backend_for(server, cache_dir=tmp_path).complete(REQ)
    replay = make_backend(f"replay:{tmp_path}")
    assert replay.complete(REQ) == "x"
    with pytest.raises(ReplayMissError, match=r"never recorded .*'something else'"):
        replay.complete(VLMRequest("system", "something else"))
    with pytest.raises(ReplayMissError):  # synthesis does not fall back on a miss
        synthesize_program("lift the red cube", KEYPOINTS, replay)


def test_failures_are_recorded_for_replay_but_retried_live(server, tmp_path):
    server.push(*[Reply(status=500)] * 3)
    with pytest.raises(VLMUnavailable) as live_error:
        backend_for(server, cache_dir=tmp_path).complete(REQ)
    with pytest.raises(VLMUnavailable) as replayed:
        make_backend(f"replay:{tmp_path}").complete(REQ)
    assert str(replayed.value) == str(live_error.value)
    server.push("recovered")  # the cache does not keep a failure: the next live call goes out
    assert backend_for(server, cache_dir=tmp_path).complete(REQ) == "recovered"
    assert make_backend(f"replay:{tmp_path}").complete(REQ) == "recovered"


def test_empty_replay_folder_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no recorded responses"):
        make_backend(f"replay:{tmp_path}")
