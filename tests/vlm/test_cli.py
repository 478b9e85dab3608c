"""`vls rewards synthesize`: offline, against the scripted server, cached, and its errors."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from tests.vlm.conftest import GOOD, GOOD_SOURCE, KEYPOINTS, answer
from vls.cli import main
from vls.rewards.compiler import compile_instruction
from vls.vlm.images import png_bytes


@pytest.fixture
def files(tmp_path):
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"keypoints": [{"id": k.id, "label": k.label, "xyz": list(k.xyz)}
                                            for k in KEYPOINTS]}))
    png = tmp_path / "scene.png"
    png.write_bytes(png_bytes(np.full((8, 8, 3), 90, np.uint8)))
    return kp, png


def test_offline_prints_the_compilers_program(files, capsys):
    kp, _ = files
    assert main(["rewards", "synthesize", "lift the red cube", "--keypoints", str(kp)]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out) == compile_instruction("lift the red cube", KEYPOINTS).to_dict()
    assert '"calls": 0' in err and '"backend": "offline"' in err


def test_model_program_after_a_repair_with_image_and_cache(files, capsys, server, monkeypatch,
                                                           tmp_path):
    kp, png = files
    monkeypatch.setenv("VLS_VLM_API_KEY", "local-key")
    server.push(answer("import os\n" + GOOD_SOURCE), GOOD)
    argv = ["rewards", "synthesize", "lift the red cube", "--keypoints", str(kp), "--image",
            str(png), "--vlm", f"openai-compatible:{server.url}/v1,vlm", "--cache",
            str(tmp_path / "cache")]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    program = json.loads(out)
    assert program["stages"][0]["source"] == GOOD_SOURCE and program["task"] == "lift the red cube"
    log = json.loads(err.split("synthesis: ", 1)[1])
    assert (log["calls"], log["repairs"], log["fallback"]) == (2, 1, None)
    _, headers, body = server.requests[0]
    assert headers["authorization"] == "Bearer local-key"
    url = body["messages"][1]["content"][1]["image_url"]["url"]
    assert base64.b64decode(url.split(",", 1)[1]) == png.read_bytes()
    assert main(argv) == 0 and len(server.requests) == 2  # answered from the cache
    assert json.loads(capsys.readouterr()[0]) == program
    replay = ["rewards", "synthesize", "lift the red cube", "--keypoints", str(kp), "--image",
              str(png), "--vlm", f"replay:{tmp_path / 'cache'}"]
    assert main(replay) == 0 and json.loads(capsys.readouterr()[0]) == program


@pytest.mark.parametrize(("extra", "why"), [
    (["--vlm", "anthropic:claude-x"], "set ANTHROPIC_API_KEY"),
    (["--vlm", "gemini:pro"], "unknown VLM backend 'gemini'"),
    (["--image", "kp"], "not a PNG file"),
])
def test_errors_are_one_line(files, capsys, monkeypatch, extra, why):
    kp, _ = files
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    extra = [str(kp) if e == "kp" else e for e in extra]
    assert main(["rewards", "synthesize", "lift it", "--keypoints", str(kp), *extra]) == 1
    out, err = capsys.readouterr()
    assert out == "" and why in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["eval", "--suite", "tabletop", "--tasks", "lift-red"],
                                     ["demo", "--tasks", "lift-red"]])
def test_eval_and_demo_check_the_vlm_spec_first(command, capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    argv = [*command, "--out", str(tmp_path / "run"), "--vlm", "openai:gpt-4o"]
    assert main(argv) == 1
    assert "set OPENAI_API_KEY" in capsys.readouterr()[1]
    assert not (tmp_path / "run" / "episodes.jsonl").exists()
