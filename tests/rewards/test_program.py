import json

import pytest
import torch

from tests.conftest import gen
from vls.policies import DiffusionPolicy, make_scheduler
from vls.policies.networks import TemporalConvDenoiser
from vls.rewards import DeltaEEF, RewardProgramError, compile_program, parse_program
from vls.steering import preset, steer

PROGRAM = {
    "task": "reach the red cube",
    "keypoints": [{"id": 0, "label": "red cube", "xyz": [0.06, 0.0, 0.0]},
                  {"id": 1, "label": "blue cube", "xyz": [-0.06, 0.0, 0.0]}],
    "stages": [{"name": "reach", "advance": 0.8, "reinforce": 0.6, "gripper": None,
                "source": "def reward(traj, kp):\n    return reach(traj, kp[0], scale=0.03)\n"}],
}


def test_json_round_trip():
    program = compile_program(json.dumps(PROGRAM))
    again = compile_program(program.to_json())
    assert again.to_dict() == program.to_dict() == PROGRAM
    assert program.keypoint_tensor().shape == (2, 3)


@pytest.mark.parametrize("change, reason", [
    ({"extra": 1}, "unknown program field"),
    ({"task": ""}, "'task'"),
    ({"keypoints": []}, "'keypoints'"),
    ({"keypoints": [{"id": 3, "label": "x", "xyz": [0, 0, 0]}]}, "ids must be 0..K-1"),
    ({"keypoints": [{"id": 0, "label": "x", "xyz": [0, "a", 0]}]}, "3 finite numbers"),
    ({"stages": []}, "'stages'"),
    ({"stages": [{"name": "s", "source": "x", "advance": 0.5, "reinforce": 0.7}]}, "thresholds"),
    ({"stages": [{"name": "s", "source": "x", "gripper": "squeeze"}]}, "'gripper'"),
    ({"stages": [{"name": "s", "source": "x", "colour": 1}]}, "unknown field"),
])
def test_structure_errors(change, reason):
    with pytest.raises(RewardProgramError, match=reason):
        parse_program({**PROGRAM, **change})


def test_stage_errors_name_the_stage():
    bad = {**PROGRAM, "stages": [PROGRAM["stages"][0],
                                 {"name": "escape", "source": "import os\n"}]}
    with pytest.raises(RewardProgramError, match=r"stage 1 \('escape'\): line 1: imports"):
        compile_program(bad)
    with pytest.raises(RewardProgramError, match="not valid JSON"):
        compile_program("{not json")


def test_a_program_stage_steers_a_policy():
    """The program's stage reward, decoded through the action space, plugs into steer()."""
    torch.manual_seed(0)
    net = TemporalConvDenoiser(4, channels=(16, 32), emb_dim=16).eval()
    policy = DiffusionPolicy(net, make_scheduler("ddpm"), 8, 8, 4)
    program = compile_program(PROGRAM, horizon=8)
    reward = program.stage_reward(0, DeltaEEF(step_m=0.01), torch.zeros(3))
    base = preset("base", particles=8)
    r_off = steer(policy, None, reward, base, gen(0)).rewards.mean()
    r_on = steer(policy, None, reward, base.replace(guidance_scale=1.0), gen(0)).rewards.mean()
    assert r_on > r_off + 0.1
    # the keypoints can be overridden (tracking): the same stage now prefers the blue cube
    moved = program.stage_reward(0, DeltaEEF(), torch.zeros(3),
                                 keypoints=program.keypoint_tensor().flip(0))
    left = torch.zeros(1, 8, 4)
    left[..., 0] = -0.75
    assert moved(left) > reward(left)


def test_a_stage_reward_can_score_only_the_executed_actions():
    """`steps`: the chunk's first k actions (those run before the next chunk is planned)."""
    program = compile_program(PROGRAM, horizon=8)
    kp = program.keypoint_tensor()
    there = kp[0] / 4  # four actions of 0.25 per axis at step_m 1 reach the first keypoint
    chunk = torch.zeros(1, 8, 4)
    chunk[0, :4, :3] = there  # the first half goes to the keypoint ...
    chunk[0, 4:, :3] = -there  # ... the second half comes back
    space = DeltaEEF(step_m=1.0)
    whole = program.stage_reward(0, space, torch.zeros(3))(chunk)
    first = program.stage_reward(0, space, torch.zeros(3), steps=4)(chunk)
    assert first > whole + 0.2
    assert program.stage_reward(0, space, torch.zeros(3), steps=8)(chunk) == whole
    with pytest.raises(ValueError, match="steps"):
        program.stage_reward(0, space, torch.zeros(3), steps=0)


def test_a_stage_says_which_keypoints_its_reward_reads():
    from vls.rewards.program import Stage, keypoints_read

    src = ("def reward(traj, kp, grip):\n"
           "    return soft_and(reach(traj, kp[3]), over(traj, kp[12] + kp[3], radius=0.02))\n")
    assert Stage("grasp", src).keypoints_read() == {3, 12}
    # the parameter's own name; computed and negative indices are not read "by id"
    assert keypoints_read("def reward(t, pts):\n    return reach(t, pts[1]) + pts[-1][0]\n"
                          ) == {1}
    assert keypoints_read("def reward(traj, kp):\n    i = 2\n    return reach(traj, kp[i])\n"
                          ) == frozenset()
    assert keypoints_read("def reward(traj, kp:\n") == frozenset()  # does not parse
    assert keypoints_read("x = 1\n") == frozenset()
