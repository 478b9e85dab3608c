"""Fixtures: the scripted server, backends pointed at it (tiny backoff), a keypoint table."""

from __future__ import annotations

import json

import pytest

from tests.vlm.fake_server import FakeVLMServer
from vls.rewards.program import Keypoint
from vls.vlm import RetryPolicy, make_backend

FAST = RetryPolicy(retries=2, backoff_s=0.01, max_backoff_s=0.02)
KEYPOINTS = [Keypoint(0, "red cube", (-0.1, 0.6, 0.02)),
             Keypoint(1, "blue cube", (0.1, 0.62, 0.02)),
             Keypoint(2, "button", (-0.25, 0.75, 0.1))]
GOOD_SOURCE = "def reward(traj, kp):\n    return reach(traj, kp[0], scale=0.05)\n"


def answer(*sources: str, **stage_fields) -> str:
    """A synthesis answer with one stage per source."""
    stages = [{"name": f"stage {i}", "source": s, "advance": 0.8, "reinforce": 0.6,
               "gripper": None} | stage_fields for i, s in enumerate(sources)]
    return json.dumps({"reasoning": "test", "stages": stages})


GOOD = answer(GOOD_SOURCE)


@pytest.fixture
def server():
    s = FakeVLMServer()
    yield s
    s.close()


def backend_for(server: FakeVLMServer, kind: str = "openai", cache_dir=None,
                timeout_s: float = 5.0, retry: RetryPolicy = FAST):
    env = {"OPENAI_API_KEY": "sk-test", "OPENAI_BASE_URL": server.url + "/v1",
           "ANTHROPIC_API_KEY": "ak-test", "ANTHROPIC_BASE_URL": server.url}
    spec = {"openai": "openai:gpt-test", "anthropic": "anthropic:claude-test",
            "compatible": f"openai-compatible:{server.url}/v1,local-vlm"}[kind]
    return make_backend(spec, cache_dir=cache_dir, timeout_s=timeout_s, retry=retry, env=env)


@pytest.fixture(params=["openai", "anthropic"])
def kind(request):
    return request.param
