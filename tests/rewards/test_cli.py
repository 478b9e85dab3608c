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


def test_compile_reads_the_scene_in_its_suite_s_frame(tmp_path):
    """`--suite` gives the compiler the suite's frame and robot: on LIBERO the Panda closes on
    a drawer's handle and pulls (Meta-World's arm, the default, hooks it), and "in front of"
    is +x; an unknown suite is refused by argparse, before any compile."""
    table = [{"id": 0, "label": "akita black bowl 1", "xyz": [-0.10, 0.05, 0.93]},
             {"id": 1, "label": "wooden cabinet 1 top drawer", "xyz": [-0.27, -0.27, 1.09]},
             {"id": 2, "label": "wooden cabinet 1 top drawer handle", "xyz": [-0.17, -0.27, 1.09]}]
    path = tmp_path / "keypoints.json"
    path.write_text(json.dumps({"keypoints": table}))
    names = {}
    for suite in (None, "libero-goal"):
        run = vls("rewards", "compile", "open the top drawer", "--keypoints", str(path),
                  *(("--suite", suite) if suite else ()))
        assert run.returncode == 0, run.stderr
        names[suite] = [s["name"] for s in json.loads(run.stdout)["stages"]]
    assert names == {None: ["reach handle", "open"], "libero-goal": ["grasp", "open"]}
    bad = vls("rewards", "compile", "open the top drawer", "--keypoints", str(path),
              "--suite", "libero-nowhere")
    assert bad.returncode == 2 and "invalid choice" in bad.stderr
