"""Reward synthesis against the scripted server: parsing, schema, sandbox rejections, repair
rounds, fallback."""

from __future__ import annotations

import json

import pytest

from tests.vlm.conftest import GOOD, GOOD_SOURCE, KEYPOINTS, answer, backend_for
from tests.vlm.fake_server import Reply
from vls.rewards.compiler import compile_instruction
from vls.rewards.program import Keypoint
from vls.vlm import SynthesisError, synthesize_program
from vls.vlm.prompts import program_system

INSTRUCTION = "lift the red cube"

HOSTILE = {
    "import": ("import os\ndef reward(traj, kp):\n    return reach(traj, kp[0])\n",
               "imports are not allowed"),
    "dunder": ("def reward(traj, kp):\n    x = ().__class__.__bases__\n"
               "    return reach(traj, kp[0])\n", "no underscore names"),
    "while": ("def reward(traj, kp):\n    while True:\n        pass\n", "`while` loops"),
    "long loop": ("def reward(traj, kp):\n    s = 0\n    for i in range(10 ** 12):\n"
                  "        s = s + 1\n    return reach(traj, kp[0])\n",
                  "exceeds the iteration budget"),
    "open": ("def reward(traj, kp):\n    open('/etc/passwd')\n    return reach(traj, kp[0])\n",
             "'open' is not allowed"),
    "negative cost": ("def reward(traj, kp):\n"
                      "    return -torch.norm(traj[:, -1] - kp[0], dim=-1)\n",
                      "must lie in [0, 1]"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_code_is_rejected_then_repaired(server, case):
    source, why = HOSTILE[case]
    server.push(answer(source), GOOD)
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server))
    assert program.stages[0].source == GOOD_SOURCE and log.fallback is None
    assert (log.calls, log.repairs) == (2, 1) and why in log.errors[0]
    repair = server.requests[1][2]["messages"][-1]["content"][0]["text"]
    assert why in repair and "previous answer" in repair and source.splitlines()[0] in repair


def test_good_answer_is_used_as_it_is(server, kind):
    server.push("Here you go:\n```json\n" + GOOD + "\n```")
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server, kind),
                                      image=b"\x89PNG\r\n\x1a\nfake")
    assert (log.calls, log.repairs, log.fallback) == (1, 0, None)
    assert program.task == INSTRUCTION and program.keypoints == KEYPOINTS
    assert program.stages[0].source == GOOD_SOURCE
    body = server.requests[0][2]
    system = body["system"] if kind == "anthropic" else body["messages"][0]["content"]
    assert system == program_system()
    assert "'red cube'" in json.dumps(body) and "approach_from_above(" in system


@pytest.mark.parametrize(("bad", "why"), [
    ("I think the robot should lift it.", "no JSON object"),
    ('{"stages": [', "not valid JSON"),
    (answer(GOOD_SOURCE, colour="red"), "unknown key(s) ['colour']"),
    (json.dumps({"stages": [], "reasoning": ""}), "needs 1 to 8 items"),
    (answer(GOOD_SOURCE, advance="high"), "advance: must be a number"),
    (answer(GOOD_SOURCE, advance=1.5), "1.5 is above the maximum 1"),
    (answer(GOOD_SOURCE, advance=0.5, reinforce=0.7), "must not exceed advance"),
    (answer(GOOD_SOURCE, gripper="squeeze"), "'squeeze' is not one of"),
    (json.dumps({"stages": [{"name": "x", "source": GOOD_SOURCE}]}), "missing key(s)"),
    (answer("def reward(traj, kp):\n    return reach(traj, kp[7])\n"), "index 7"),
])
def test_schema_and_validator_errors_go_back_to_the_model(server, bad, why):
    server.push(bad, GOOD)
    _, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server))
    assert log.repairs == 1 and why in log.errors[0], log.errors
    assert why in server.requests[1][2]["messages"][-1]["content"][0]["text"]


def test_exhausted_repairs_fall_back_to_the_offline_compiler(server):
    server.push(*[answer(HOSTILE["import"][0])] * 3)
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server), repairs=2)
    assert len(server.requests) == 3 and (log.calls, log.repairs) == (3, 2)
    assert log.fallback.startswith("offline compiler (no valid program after 2 repair")
    assert program.to_dict() == compile_instruction(INSTRUCTION, KEYPOINTS).to_dict()


def test_previous_program_takes_over_before_the_compiler(server):
    previous = compile_instruction("press the button", KEYPOINTS)
    server.push("nonsense", "nonsense")
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server), repairs=1,
                                      previous=previous)
    assert program is previous and log.fallback.startswith("previous program")


def test_unreachable_model_falls_back_at_once(server):
    server.push(*[Reply(status=503)] * 3)
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, backend_for(server))
    assert len(server.requests) == 3 and log.calls == 1  # one request, three attempts
    assert "could not be reached" in log.fallback and program.stages[0].name == "grasp"


def test_no_fallback_left_raises_with_the_log(server):
    server.push("no", "no", "no")
    with pytest.raises(SynthesisError, match="offline compiler") as e:
        synthesize_program("juggle three oranges", KEYPOINTS, backend_for(server))
    assert e.value.log.calls == 3 and e.value.log.fallback.startswith("none")


def test_offline_backend_is_the_compiler():
    program, log = synthesize_program(INSTRUCTION, KEYPOINTS, None)
    assert log.calls == 0 and log.backend == "offline"
    assert program.to_dict() == compile_instruction(INSTRUCTION, KEYPOINTS).to_dict()


def test_the_fallback_compiles_in_the_suite_s_frame(server):
    """A model that never answers well falls back to the offline compiler in the frame the
    episode passes (`Suite.compiler_frame()`): a LIBERO Panda grasps the drawer's handle where
    Meta-World's frame would hook it; the offline backend alone takes the frame too."""
    table = [Keypoint(0, "wooden cabinet 1 top drawer", (-0.27, -0.27, 1.09)),
             Keypoint(1, "wooden cabinet 1 top drawer handle", (-0.17, -0.27, 1.09))]
    frame = {"grasp_handles": True, "front": (1.0, 0.0), "ahead": (1.0, 0.0)}
    server.push("no", "no")
    program, log = synthesize_program("open the top drawer", table, backend_for(server),
                                      repairs=1, frame=frame)
    assert log.fallback.startswith("offline compiler")
    assert [s.name for s in program.stages] == ["grasp", "open"]
    assert program.to_dict() == compile_instruction("open the top drawer", table,
                                                    **frame).to_dict()
    alone, _ = synthesize_program("open the top drawer", table, None, frame=frame)
    assert [s.name for s in alone.stages] == ["grasp", "open"]
    plain, _ = synthesize_program("open the top drawer", table, None)
    assert [s.name for s in plain.stages] == ["reach handle", "open"]
