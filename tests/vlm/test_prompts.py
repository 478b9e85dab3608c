"""The prompt files: complete, in sync with the sandbox, worked examples that validate."""

from __future__ import annotations

import json

from tests.vlm.conftest import KEYPOINTS
from vls.rewards import primitives, sandbox
from vls.rewards.program import compile_program
from vls.vlm import prompts
from vls.vlm.schema import load_schema, parse_program_response


def test_system_prompt_names_every_primitive_and_allowed_function():
    text = prompts.program_system()
    for name, fn in primitives.PRIMITIVES.items():
        assert f"`{name}(" in text, name
        assert (fn.__doc__ or "").split()[0] in text
    for name in sandbox.TORCH_FUNCTIONS | sandbox.TENSOR_ATTRIBUTES | sandbox.FUNCTIONAL:
        assert name in text
    assert "$" not in text.replace("$comment", "")  # every placeholder was filled
    assert json.dumps(load_schema("program_response")["properties"]["stages"]["maxItems"]) in text
    assert "[B, T + 1, 3]" in text and "metres" in text


def test_worked_examples_are_valid_programs():
    ex = json.loads(prompts.read("examples.json"))
    assert len(ex["examples"]) >= 3
    for e in ex["examples"]:
        stages = parse_program_response(json.dumps(e["answer"]))
        compile_program({"task": e["instruction"], "keypoints": ex["keypoints"],
                         "stages": stages}, horizon=16, run_checks=True)
        assert e["instruction"] in prompts.program_system()


def test_user_prompt_has_the_table_in_fixed_precision():
    text = prompts.program_user("  lift the red cube ", KEYPOINTS, has_image=True)
    assert "Instruction: lift the red cube\n" in text
    assert "  0  'red cube'" in text and "[-0.100, 0.600, 0.020]" in text
    assert "image" in text and "image" not in prompts.program_user("x", KEYPOINTS, False)
