"""The answer parsers on untrusted text: each fault is a ResponseError naming the place."""

from __future__ import annotations

import json

import pytest

from vls.vlm.schema import ResponseError, extract_json, parse_program_response

STAGE = {"name": "reach", "source": "def reward(traj, kp):\n    return reach(traj, kp[0])\n",
         "advance": 0.8, "reinforce": 0.6, "gripper": None}


@pytest.mark.parametrize(("text", "why"), [
    ("[" * 100_000 + "{" + "]" * 100_000, "too long"),
    ('{"a": ' * 5000 + "1" + "}" * 5000, "nested too deeply"),
    (json.dumps({"stages": [STAGE | {"advance": float("nan")}]}), "finite"),
    (json.dumps({"stages": [STAGE | {"advance": True}]}), "must be a number"),
    (json.dumps({"stages": [STAGE | {"name": ""}]}), "must not be empty"),
    (json.dumps({"stages": [STAGE] * 9}), "needs 1 to 8 items, got 9"),
    (json.dumps({"stages": [STAGE], "task": "x"}), "answer: unknown key(s) ['task']"),
    (json.dumps({"stages": "reach"}), "answer.stages: must be an array"),
    (json.dumps([STAGE]), "answer: must be an object, got list"),
])
def test_faults(text, why):
    with pytest.raises(ResponseError) as e:
        parse_program_response(text)
    assert why in str(e.value)


def test_fenced_and_surrounded_json_is_found():
    data = {"stages": [STAGE]}
    for text in (json.dumps(data), f"Sure.\n```json\n{json.dumps(data)}\n```\nDone.",
                 f"Answer: {json.dumps(data)} -- hope this helps"):
        assert extract_json(text) == data
    assert parse_program_response(json.dumps(data)) == [STAGE]
