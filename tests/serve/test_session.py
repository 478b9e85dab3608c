"""The session's replay of observed states (no network): executed actions, history, errors."""

from __future__ import annotations

import numpy as np
import pytest

from vls.control import StateKeypoints, VLSController
from vls.envs.tabletop.env import TabletopEnv
from vls.serve import ProtocolError, Session, parse
from vls.serve.robot import keypoint_field


@pytest.fixture()
def episode():
    env = TabletopEnv("lift-red")
    obs, info = env.reset(seed=0)
    source = StateKeypoints(env)
    source.table()
    return env, obs, source, info["instruction"]


def _executed_counts(monkeypatch) -> list[int]:
    counts: list[int] = []
    events = VLSController._execution_events

    def count(self, kp, hand):
        counts.append(len(self.executed))
        return events(self, kp, hand)

    monkeypatch.setattr(VLSController, "_execution_events", count)
    return counts


@pytest.mark.parametrize("rows, executed, history", [(8, 8, 2), (3, 3, 2), (1, 1, 2)])
def test_rows_are_replayed_as_executed_actions(engine, episode, monkeypatch, rows, executed,
                                               history):
    env, obs, source, instruction = episode
    counts = _executed_counts(monkeypatch)
    session = Session(engine)
    r0 = session.infer(parse({"state": obs[None], "prompt": instruction, "reset": True,
                              "keypoints": keypoint_field(source)}, 41))
    assert r0["actions"].shape == (8, 4) and r0["actions"].dtype == np.float32
    observed = [env.step(a)[0] for a in r0["actions"][:rows]]
    session.infer(parse({"state": np.stack(observed), "keypoints": keypoint_field(source)}, 41))
    assert counts == [0, executed]
    assert len(session.runner.history) == history
    assert np.array_equal(session.runner.history[-1], observed[-1].astype(np.float32))


def test_a_flat_state_counts_the_whole_last_response_as_executed(engine, episode, monkeypatch):
    env, obs, source, instruction = episode
    counts = _executed_counts(monkeypatch)
    session = Session(engine)
    r0 = session.infer(parse({"state": obs, "prompt": instruction,
                              "keypoints": keypoint_field(source)}, 41))
    for a in r0["actions"]:
        obs = env.step(a)[0]
    r1 = session.infer(parse({"state": obs, "keypoints": keypoint_field(source)}, 41))
    assert counts == [0, 8] and len(session.runner.history) == 1
    assert r1["steering"]["chunk"] == 1 and r1["steering"]["episode"] == 0


def test_requests_that_do_not_fit_the_episode_are_refused_without_changing_it(engine, episode):
    _, obs, source, instruction = episode
    session = Session(engine)
    kp = keypoint_field(source)
    with pytest.raises(ProtocolError, match="needs 'prompt'"):
        session.infer(parse({"state": obs, "keypoints": kp}, 41))
    with pytest.raises(ProtocolError, match="needs keypoint 'labels'"):
        session.infer(parse({"state": obs, "prompt": instruction,
                             "keypoints": {"xyz": kp["xyz"]}}, 41))
    with pytest.raises(ProtocolError, match="grounding"):
        session.infer(parse({"state": obs, "prompt": instruction}, 41))
    assert session.runner is None
    session.infer(parse({"state": obs, "prompt": instruction, "keypoints": kp}, 41))
    chunk = session.runner.chunk_index
    with pytest.raises(ProtocolError, match="9 rows, but the last response had 8"):
        session.infer(parse({"state": np.stack([obs] * 9), "keypoints": kp}, 41))
    with pytest.raises(ProtocolError, match="differ from the episode's table"):
        session.infer(parse({"state": obs, "keypoints": {**kp, "labels": kp["labels"][::-1]}},
                            41))
    with pytest.raises(ProtocolError, match="the episode's table"):
        session.infer(parse({"state": obs, "keypoints": {"xyz": kp["xyz"][:2]}}, 41))
    assert session.runner.chunk_index == chunk and len(session.runner.queue) == 7
    assert session.infer(parse({"state": obs, "keypoints": kp}, 41))["steering"]["chunk"] == 1


def test_an_instruction_that_does_not_compile_runs_unsteered_and_says_why(engine, episode):
    _, obs, source, _ = episode
    out = Session(engine).infer(parse({"state": obs, "prompt": "dance a little jig",
                                       "keypoints": keypoint_field(source)}, 41))
    assert out["steering"]["steered"] is False and out["steering"]["program_error"]
    assert out["actions"].shape == (8, 4)


def test_the_served_suite_s_frame_reaches_the_compiler(engine, episode, monkeypatch):
    """A session compiles in its suite's frame (`Suite.compiler_frame`): the direction words of
    a LIBERO robot's requests are LIBERO's, not Meta-World's."""
    import vls.serve.session as session_module
    from vls.envs.suites import get_suite
    from vls.rewards.program import Keypoint
    from vls.serve.synthesis import synthesize_program

    seen = []

    def spy(*args, **kwargs):
        seen.append(args[5] if len(args) > 5 else kwargs.get("frame"))
        return synthesize_program(*args, **kwargs)

    monkeypatch.setattr(session_module, "synthesize_program", spy)
    _, obs, source, instruction = episode
    Session(engine).infer(parse({"state": obs, "prompt": instruction,
                                 "keypoints": keypoint_field(source)}, 41))
    assert seen == [get_suite(engine.config.suite).compiler_frame()]
    cube = [Keypoint(0, "red cube", (0.0, 0.0, 0.9))]
    for suite, left in (("tabletop", "[-1.000, 0.000, 0.000]"),
                        ("libero-goal", "[0.000, -1.000, 0.000]")):
        program, _ = synthesize_program(None, "push the red cube left", cube, 16,
                                        frame=get_suite(suite).compiler_frame())
        assert f"kp[0] + 0.10 * torch.tensor({left})" in program.stages[1].source
