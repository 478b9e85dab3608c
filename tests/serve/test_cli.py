"""`vls serve` as a process and `vls robot` against it, on tiny settings."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading

import pytest

from tests.serve.conftest import METHOD, POLICY, reference
from vls.cli import main


@pytest.fixture(scope="module")
def served_port():
    proc = subprocess.Popen([sys.executable, "-m", "vls.cli", "serve", "--policy", POLICY,
                             "--method", METHOD, "--port", "0", "--log-level", "warning"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(120)
    try:
        match = re.search(r"ws://127\.0\.0\.1:(\d+)", line[0] if line else "")
        assert match, f"vls serve printed no address: {line!r}"
        yield int(match.group(1))
    finally:
        proc.terminate()
        proc.wait(30)


def test_vls_robot_runs_episodes_against_vls_serve(served_port, capsys):
    assert main(["robot", "--suite", "tabletop", "--server", f"ws://127.0.0.1:{served_port}",
                 "--task", "lift-red", "--ood", "position", "--seed", "3", "--episodes", "2",
                 "--max-steps", "8", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["server"]["method"] == METHOD and len(result["episodes"]) == 2
    for rec in result["episodes"]:
        ref = reference("lift-red", "position", rec["seed"], 8)
        assert (rec["steps"], rec["success"], rec["stage_reached"]) == \
            (ref["steps"], ref["success"], ref["stage_reached"])
        assert [s["reward"] for s in rec["steering"]] == [r["reward"] for r in ref["trace"]]
    assert [r["seed"] for r in result["episodes"]] == [3, 4]


def test_text_output_and_clear_errors(served_port, capsys):
    assert main(["robot", "--server", f"ws://127.0.0.1:{served_port}", "--task", "lift-red",
                 "--max-steps", "8"]) == 0
    assert "lift-red (none): " in capsys.readouterr().out
    assert main(["robot", "--server", f"ws://127.0.0.1:{served_port}", "--task", "fly"]) == 1
    assert "unknown tabletop task 'fly'" in capsys.readouterr().err
    assert main(["serve", "--policy", POLICY, "--vlm", "openai:gpt-4o"]) == 1
    assert "--vlm 'openai:gpt-4o'" in capsys.readouterr().err
    assert main(["serve", "--policy", POLICY, "--method", "dynaguide"]) == 1
    assert "dynaguide" in capsys.readouterr().err
    assert main(["serve", "--policy", "no-such-policy"]) == 1
    assert "--policy 'no-such-policy'" in capsys.readouterr().err
    assert main(["serve", "--policy", POLICY, "--workspace", "0,0,0,1,1"]) == 1
    assert "expected six numbers" in capsys.readouterr().err
    assert main(["serve", "--policy", POLICY, "--workspace", "0,0,0,1,1,-1"]) == 1
    assert "low < high" in capsys.readouterr().err
