"""Keypoints from simulator state, and every benchmark instruction compiling to the right plan."""

import re

import pytest
import torch

pytest.importorskip("mujoco")

from vls.control import StateKeypoints
from vls.envs.metaworld import TASKS as MW_TASKS
from vls.envs.metaworld import MetaWorldEnv
from vls.envs.tabletop.env import TabletopEnv
from vls.envs.tabletop.tasks import TASKS
from vls.rewards.compiler import CompileError, compile_instruction


def _final_stage(task):
    if task.part is not None:
        return {"drawer": "open" if task.goal > task.start else "close",
                "window": "slide right" if task.goal > task.start else "slide left",
                "buttonbox": "press",
                "lever": "move down" if task.goal > task.start else "move up"}[task.part]
    return "lift" if task.motion == "lift" else "push"


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_tabletop_phrasing_compiles_to_its_task(name):
    task = TASKS[name]
    env = TabletopEnv(name, ood="distractor")
    env.reset(seed=2)
    table = StateKeypoints(env).table()
    # the training templates compile to their task; a held-out phrasing (the compiler is frozen
    # against them, issue 20) compiles to its task or is refused, never misread as another
    for text in task.instructions + task.held_out:
        try:
            program = compile_instruction(text, table)
        except CompileError:
            assert text in task.held_out, text
            continue
        assert program.stages[-1].name == _final_stage(task), text
        if task.cube:  # the program refers to the right cube
            cube = next(k.id for k in table if k.label == f"{task.cube} cube")
            assert f"kp[{cube}]" in program.stages[-1].source, text


@pytest.mark.parametrize("name", sorted(MW_TASKS))
def test_every_metaworld_instruction_compiles(name):
    env = MetaWorldEnv(name)
    env.reset(seed=2)
    table = StateKeypoints(env).table()
    want = {"drawer-open": "open", "door-open": "open door", "button-press": "press",
            "window-open": ("open window", "slide right"), "pick-place": "place",
            "push": "push", "reach": "reach"}[name]
    for text in MW_TASKS[name].instructions:
        assert compile_instruction(text, table).stages[-1].name in want, text


def test_state_keypoints_track_objects():
    env = TabletopEnv("lift-red")
    env.reset(seed=1)
    source = StateKeypoints(env)
    table = source.table()
    labels = [k.label for k in table]
    assert {"red cube", "blue cube", "pink cube", "drawer handle", "button", "lever"} <= set(
        labels)
    before = source.positions()
    assert before.shape == (len(table), 3)
    assert torch.allclose(before, torch.tensor([k.xyz for k in table]), atol=1e-6)
    red = labels.index("red cube")
    env.data.qpos[env._qadr("red_cube_free"):env._qadr("red_cube_free") + 3] += [0.05, 0, 0]
    import mujoco

    mujoco.mj_forward(env.model, env.data)
    assert source.positions()[red, 0] == pytest.approx(float(before[red, 0]) + 0.05, abs=1e-6)
    env = TabletopEnv("lift-red", ood="distractor")
    env.reset(seed=1)
    assert len(StateKeypoints(env).table()) > len(table)  # distractors are listed too


@pytest.mark.parametrize("suite", ["tabletop", "metaworld"])
def test_decoded_tcp_reaches_where_the_real_tcp_goes(suite):
    """The decoder's workspace is the tcp's: pressing down, decoded and simulated tcp agree."""
    import numpy as np

    from vls.envs.suites import get_suite
    from vls.evaluation.episode import action_space
    from vls.training import checkpoint

    s = get_suite(suite)
    task = "push-red-left" if suite == "tabletop" else "reach"
    ckpt = checkpoint.load("tabletop-play-diffusion" if suite == "tabletop"
                           else "metaworld-reach-diffusion")
    env = s.make_env(task, "none")
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.array([0.0, 0.0, -1.0, -1.0]))
    tcp_now = obs[:3] + np.array(s.tcp_offset)
    real_tcp = env.tcp if suite == "tabletop" else env.env.tcp_center
    assert np.allclose(tcp_now, real_tcp, atol=0.01)
    space = action_space(suite, ckpt)
    down = torch.zeros(1, 16, 4)
    down[..., 2] = -1.0
    down[..., 3] = -1.0
    norm = space.normalizer
    chunk = (down - torch.tensor(norm.offset)) / torch.tensor(norm.scale)  # policy units
    start = torch.tensor(tcp_now + [0, 0, 0.1], dtype=torch.float32)
    path = space.decode(chunk, start).positions
    assert abs(float(path[0, -1, 2]) - float(real_tcp[2])) < 0.015  # floor where the tcp stops


@pytest.mark.parametrize("name", ["lift-red", "push-blue-left", "push-pink-right"])
def test_instruction_perturbation_phrasings_compile_to_the_right_cube(name):
    task = TASKS[name]
    named_by_place = 0
    for seed in range(12):  # half the seeds name the cube by place ("the middle cube")
        env = TabletopEnv(name, ood="instruction")
        env.reset(seed=seed)
        table = StateKeypoints(env).table()
        cube = next(k.id for k in table if k.label == f"{task.cube} cube")
        relational = re.search(r"\b(leftmost|rightmost|middle)\b", env.instruction)
        try:
            program = compile_instruction(env.instruction, table)
        except CompileError:  # a held-out phrasing it does not know: refused, not misread
            assert not relational, env.instruction
            continue
        assert f"kp[{cube}]" in program.stages[-1].source, env.instruction
        named_by_place += bool(relational)
    assert named_by_place >= 3
