"""Stage decisions by a model: valid, malformed, out of range, unreachable -> offline rules."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from tests.vlm.conftest import KEYPOINTS, backend_for
from tests.vlm.fake_server import Reply
from vls.control.stages import Decision, OfflineStageManager, StageContext, StageManager
from vls.control.triggers import Event
from vls.rewards.compiler import compile_instruction
from vls.vlm import VLMStageManager
from vls.vlm.images import png_bytes

PROGRAM = compile_instruction("pick up the red cube and place it on the blue cube", KEYPOINTS)
IMAGE = png_bytes(np.full((6, 6, 3), 200, np.uint8))
HISTORY = [{"chunk": 2, "stage": 0, "event": "gripper_closed",
            "decision": {"action": "advance", "stage": None, "reason": ""}, "manager": "x"}]


def _ctx(stage=1, reward=0.25, image=None):
    return StageContext(PROGRAM, stage, chunk=5, reward=reward, history=list(HISTORY),
                        image=image)


def _decision(**fields):
    return json.dumps(fields)


def test_is_a_stage_manager(server):
    assert isinstance(VLMStageManager(backend_for(server)), StageManager)


@pytest.mark.parametrize(("text", "expected"), [
    (_decision(action="advance", reason="the cube is above the target"), Decision("advance")),
    (_decision(action="hold"), Decision("hold")),
    (_decision(action="retry"), Decision("retry")),
    (_decision(action="goto", stage=0, reason="dropped it"), Decision("goto", 0)),
    ("```json\n" + _decision(action="goto", stage=2) + "\n```", Decision("goto", 2)),
])
def test_valid_answers(server, kind, text, expected):
    server.push(text)
    m = VLMStageManager(backend_for(server, kind), image=lambda: IMAGE)
    d = m.decide(Event.STALL, _ctx())
    assert (d.action, d.stage) == (expected.action, expected.stage)
    assert d.reason.startswith("vlm:") and m.calls == 1 and m.fallbacks == 0
    sent = json.dumps(server.requests[0][2])
    assert "stage 1 (lift)" in sent and "event `stall`" in sent and "reward 0.250" in sent
    assert "event gripper_closed -> advance (model)" in sent  # the history
    assert base64.b64encode(IMAGE).decode() in sent


@pytest.mark.parametrize(("bad", "why"), [
    ("advance!", "no JSON object"),
    (_decision(action="jump"), "'jump' is not one of"),
    (_decision(action="goto"), "'goto' needs 'stage'"),
    (_decision(action="goto", stage=4), "out of range; the program has stages 0..3"),
    (_decision(action="goto", stage=-1), "below the minimum"),
    (_decision(action="goto", stage=1.5), "must be an integer"),
    (_decision(action="hold", stage=1), "only for 'goto'"),
    (_decision(action="hold", confidence=0.9), "unknown key(s) ['confidence']"),
])
def test_malformed_answer_is_asked_again_then_offline(server, bad, why):
    server.push(bad, bad)
    m = VLMStageManager(backend_for(server), attempts=2)
    d = m.decide(Event.STALL, _ctx())
    assert d == Decision("retry", reason=d.reason)  # the offline rule for STALL
    assert d.reason.startswith("offline fallback (invalid answer") and why in d.reason
    assert len(server.requests) == 2 and m.fallbacks == 1
    assert why in server.requests[1][2]["messages"][-1]["content"][0]["text"]


def test_second_answer_fixes_the_first(server):
    server.push(_decision(action="goto", stage=9), _decision(action="goto", stage=0))
    d = VLMStageManager(backend_for(server)).decide(Event.DROPPED, _ctx(stage=2))
    assert (d.action, d.stage) == ("goto", 0) and len(server.requests) == 2


def test_unreachable_model_gives_the_offline_decision(server):
    server.push(*[Reply(status=429)] * 3)
    m = VLMStageManager(backend_for(server))
    ctx = _ctx(stage=0)
    d = m.decide(Event.CLOSED, ctx)
    assert (d.action, d.stage) == (OfflineStageManager().decide(Event.CLOSED, ctx).action, None)
    assert "model unavailable" in d.reason and "HTTP 429" in d.reason
    assert len(server.requests) == 3 and m.calls == 1  # one request, all retries spent


def test_context_image_is_preferred_and_arrays_are_encoded(server):
    server.push(_decision(action="hold"))
    rgb = np.zeros((3, 4, 3), np.uint8)
    VLMStageManager(backend_for(server), image=lambda: IMAGE).decide(
        Event.ADVANCE, _ctx(image=rgb))
    assert base64.b64encode(png_bytes(rgb)).decode() in json.dumps(server.requests[0][2])
