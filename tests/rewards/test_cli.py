"""`vls rewards check` and `vls rewards compile`: exit codes, one-line reasons, no traceback."""

import json
import subprocess
import sys

import pytest

KEYPOINTS = [{"id": 0, "label": "red cube", "xyz": [-0.1, 0.6, 0.02]},
             {"id": 1, "label": "blue cube", "xyz": [0.1, 0.6, 0.02]}]


def vls(*args):
    return subprocess.run([sys.executable, "-m", "vls.cli", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.fixture
def kp_file(tmp_path):
    path = tmp_path / "keypoints.json"
    path.write_text(json.dumps(KEYPOINTS))
    return path


def test_compile_then_check(kp_file, tmp_path):
    run = vls("rewards", "compile", "lift the red cube", "--keypoints", str(kp_file))
    assert run.returncode == 0, run.stderr
    program = json.loads(run.stdout)
    assert [s["name"] for s in program["stages"]] == ["grasp", "lift"]
    prog_file = tmp_path / "program.json"
    prog_file.write_text(run.stdout)
    check = vls("rewards", "check", str(prog_file))
    assert check.returncode == 0 and "valid program, 2 stage(s) (grasp, lift)" in check.stdout


@pytest.mark.parametrize("name, text, reason", [
    ("escape.py", "import os\ndef reward(traj, kp):\n    return os.getcwd()\n", "imports"),
    ("cost.py", "def reward(traj, kp):\n    return -torch.norm(traj[:, -1] - kp[0], dim=-1)\n",
     "[0, 1]"),
    ("hang.py", "def reward(traj, kp):\n    while True:\n        pass\n", "while"),
    ("broken.json", "{\"task\": ", "not valid JSON"),
    ("binary.py", "\udcff", "not UTF-8"),
])
def test_check_rejects_with_one_line(tmp_path, name, text, reason):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    run = vls("rewards", "check", str(path))
    assert run.returncode == 1
    assert reason in run.stderr and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_check_accepts_a_reward_file(tmp_path):
    path = tmp_path / "good.py"
    path.write_text("def reward(traj, kp):\n    return reach(traj, kp[0])\n")
    run = vls("rewards", "check", str(path))
    assert run.returncode == 0 and "valid reward function" in run.stdout


def test_compile_errors_are_one_line(kp_file, tmp_path):
    run = vls("rewards", "compile", "juggle the cubes", "--keypoints", str(kp_file))
    assert run.returncode == 1 and "Understood forms" in run.stderr
    assert "Traceback" not in run.stderr
    missing = vls("rewards", "compile", "lift the red cube", "--keypoints", str(tmp_path / "no"))
    assert missing.returncode == 1 and "no such file" in missing.stderr
