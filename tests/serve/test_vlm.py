"""`vls serve --vlm`: a model (a local chat-completions server here) writes the episode's program
from the observation's image and keypoint table; its failures leave the episode running."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.serve.conftest import METHOD, POLICY
from tests.vlm.fake_server import FakeVLMServer, Reply
from vls.control import StateKeypoints
from vls.envs.tabletop.env import TabletopEnv
from vls.serve import Engine, ProtocolError, ServeConfig, Session, parse
from vls.serve.robot import keypoint_field

SOURCE = "def reward(traj, kp):\n    return reach(traj, kp[0], scale=0.05)\n"
ANSWER = json.dumps({"reasoning": "reach the red cube", "stages": [
    {"name": "model reach", "source": SOURCE, "advance": 0.8, "reinforce": 0.6,
     "gripper": None}]})


@pytest.fixture()
def model():
    s = FakeVLMServer()
    yield s
    s.close()


def test_served_episode_takes_the_model_s_program_and_image(model):
    engine = Engine.load(ServeConfig(POLICY, method=METHOD,
                                     vlm=f"openai-compatible:{model.url}/v1,local-vlm"))
    env = TabletopEnv("lift-red")
    obs, info = env.reset(seed=0)
    source = StateKeypoints(env)
    source.table()
    image = np.zeros((32, 48, 3), np.uint8)
    model.push(ANSWER)
    out = Session(engine).infer(parse({"state": obs, "prompt": info["instruction"],
                                       "keypoints": keypoint_field(source), "image": image}, 41))
    steering = out["steering"]
    assert steering["steered"] and steering["stage_name"] == "model reach"
    assert steering["stages"] == 1 and steering["program_error"] is None
    route, _, body = model.requests[0]
    parts = body["messages"][-1]["content"]
    assert route == "openai" and any(p.get("type") == "image_url" and p["image_url"][
        "url"].startswith("data:image/png;base64,") for p in parts)
    assert "red cube" in json.dumps(body)  # the keypoint table went with it

    # the model answers garbage every time: the offline compiler's program takes over
    model.responder = lambda route, body: Reply("not json at all")
    out = Session(engine).infer(parse({"state": obs, "prompt": info["instruction"],
                                       "keypoints": keypoint_field(source)}, 41))
    assert out["steering"]["steered"] and out["steering"]["stage_name"] != "model reach"

    with pytest.raises(ProtocolError, match="image"):
        Session(engine).infer(parse({"state": obs, "prompt": info["instruction"],
                                     "keypoints": keypoint_field(source),
                                     "image": image.astype(np.float32)}, 41))


def test_bad_vlm_spec_and_missing_key_are_refused_at_start_up(monkeypatch):
    from vls.serve.synthesis import ServeConfigError

    with pytest.raises(ServeConfigError, match="--vlm"):
        ServeConfig(POLICY, vlm="magic:thing")
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    with pytest.raises(ServeConfigError, match="ANTHROPIC_API_KEY"):
        Engine.load(ServeConfig(POLICY, vlm="anthropic:claude"))
