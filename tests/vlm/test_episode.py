"""An eval episode with a model over the scripted server, and its exact replay."""

from __future__ import annotations

import base64
import json

import pytest

pytest.importorskip("mujoco")

from tests.vlm.conftest import FAST, answer
from tests.vlm.fake_server import FakeVLMServer, Reply
from vls.evaluation import harness
from vls.evaluation.episode import EpisodeSpec, run_episode
from vls.vlm.images import PNG_SIGNATURE

POLICY = "tabletop-play-diffusion"
# thresholds 0: every chunk's reward is above "advance", so the trigger fires and asks
PROGRAM = answer("def reward(traj, kp):\n    return reach(traj, kp[0], scale=0.05)\n",
                 "def reward(traj, kp):\n    return touch(traj, kp[1])\n",
                 advance=0.0, reinforce=0.0)


def _responder(route, body):
    system = body["messages"][0]["content"] if route == "openai" else body["system"]
    if system.startswith("You write reward programs"):
        return Reply(PROGRAM)
    return Reply(json.dumps({"action": "advance", "reason": "looks done"}))


@pytest.fixture
def model():
    s = FakeVLMServer(_responder)
    yield s
    s.close()


def _spec(vlm, cache=None, steps=16):
    return EpisodeSpec("tabletop", "lift-red", "none", 3, "vls", POLICY, max_steps=steps,
                       vlm=vlm, vlm_cache=cache)


def _strip(rec):
    rec = {k: v for k, v in rec.items() if k not in ("chunk_ms", "vlm")}
    rec["trace"] = [{k: v for k, v in row.items() if k != "ms"} for row in rec["trace"]]
    return rec


def test_episode_uses_the_model_and_replays_exactly(model, tmp_path):
    spec = f"openai-compatible:{model.url}/v1,test-vlm"
    live = run_episode(_spec(spec, str(tmp_path)), trace=True)
    assert live["vlm"] == spec and live["program_error"] is None
    assert live["reward_synthesis_calls"] == 1 and live["reward_synthesis_repairs"] == 0
    assert live["reward_synthesis_fallback"] is None and live["stages"] == 2
    assert live["stage_decision_calls"] >= 1 and live["stage_decision_fallbacks"] == 0
    assert len(model.requests) == 1 + live["stage_decision_calls"]
    assert live["trace"][0]["next_stage"] == 1  # the model's "advance"
    url = model.requests[0][2]["messages"][1]["content"][1]["image_url"]["url"]
    assert base64.b64decode(url.split(",", 1)[1]).startswith(PNG_SIGNATURE)  # the camera view

    n = len(model.requests)
    replayed = run_episode(_spec(f"replay:{tmp_path}"), trace=True)
    assert len(model.requests) == n  # nothing sent
    assert _strip(replayed) == _strip(live)


def test_model_down_falls_back_and_the_episode_goes_on(tmp_path, monkeypatch):
    monkeypatch.setattr("vls.vlm.spec.DEFAULT_RETRY", FAST)
    s = FakeVLMServer()  # answers every request with HTTP 500
    try:
        spec = f"openai-compatible:{s.url}/v1,test-vlm"
        rec = run_episode(_spec(spec, str(tmp_path), steps=8))
    finally:
        s.close()
    assert rec["reward_synthesis_fallback"].startswith("offline compiler (the model could not")
    assert rec["program_error"] is None and rec["stages"] == 2 and rec["steps"] == 8
    assert len(s.requests) == 3 * (1 + rec["stage_decision_calls"])  # 3 attempts each


def test_offline_records_have_no_model_fields_and_resume_keys_match(tmp_path):
    rec = run_episode(_spec("offline", steps=8))
    assert not {"vlm", "reward_synthesis_repairs", "stage_decision_calls"} & set(rec)
    assert rec["reward_synthesis_calls"] == 1
    assert harness.record_key(rec) == _spec("offline", steps=8).key()
    specs = harness.plan("tabletop", ["lift-red"], "none", ["base"], 1, 3, POLICY,
                         max_steps=8, vlm="replay:somewhere")
    assert specs[0].key()[-2:] == ("replay:somewhere", "state")
    assert harness.with_vlm_cache(specs[0], tmp_path) is specs[0]
    live = harness.plan("tabletop", ["lift-red"], "none", ["vls"], 1, 3, POLICY, vlm="openai:m")
    assert harness.with_vlm_cache(live[0], tmp_path).vlm_cache == str(tmp_path / "vlm-cache")


def test_eval_caches_under_out_and_replays_from_there(model, tmp_path):
    spec = f"openai-compatible:{model.url}/v1,test-vlm"
    plan = harness.plan("tabletop", ["lift-red"], "none", ["vls"], 1, 5, POLICY, max_steps=8,
                        vlm=spec)
    (live,) = harness.evaluate(plan, tmp_path / "live", progress=False)
    cache = tmp_path / "live" / "vlm-cache"
    assert list(cache.glob("*/backend.json")) and live["reward_synthesis_calls"] == 1
    n = len(model.requests)
    replay = harness.plan("tabletop", ["lift-red"], "none", ["vls"], 1, 5, POLICY, max_steps=8,
                          vlm=f"replay:{cache}")
    (again,) = harness.evaluate(replay, tmp_path / "replay", progress=False)
    assert len(model.requests) == n and not (tmp_path / "replay" / "vlm-cache").exists()
    drop = ("chunk_ms", "vlm")
    assert {k: v for k, v in again.items() if k not in drop} == {
        k: v for k, v in live.items() if k not in drop}
    assert harness.evaluate(replay, tmp_path / "replay", progress=False) == [again]  # resumed
