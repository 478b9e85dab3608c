"""The CALVIN-like tabletop: experts, success checks, perturbations, cameras."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("metaworld")

from vls.envs.rendering import backproject, project
from vls.envs.tabletop.env import STATE_FIELDS, TabletopEnv, TabletopError, state_slices
from vls.envs.tabletop.layouts import OOD_KINDS, in_training_range
from vls.envs.tabletop.scene import CUBE_HALF, PARKED_Z
from vls.envs.tabletop.tasks import LIFT_M, PUSH_M, TASKS, fraction_to_q


def rollout(env, seed):
    obs, _ = env.reset(seed=seed)
    policy = env.expert(seed=seed)
    for _ in range(env.max_steps):
        obs, _, success, truncated, _ = env.step(policy.get_action(obs))
        if success or truncated:
            return success
    return False


def test_task_table():
    groups = [t.group for t in TASKS.values()]
    assert groups.count("articulated") >= 6 and groups.count("movable") >= 6
    assert all(len(t.instructions) >= 3 and len(t.held_out) >= 2 for t in TASKS.values())
    assert all(not set(t.instructions) & set(t.held_out) for t in TASKS.values())


@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_succeeds_in_distribution(name):
    env = TabletopEnv(name)
    assert all(rollout(env, seed) for seed in (0, 1))


@pytest.mark.parametrize("name", sorted(TASKS))
def test_not_successful_at_reset(name):
    env = TabletopEnv(name)
    for seed in range(3):
        env.reset(seed=seed)
        _, _, success, _, _ = env.step(np.zeros(4))
        assert not success


def set_part(env, part, fraction):
    from vls.envs.tabletop.scene import JOINTS

    adr = env.model.jnt_qposadr[env.model.joint(JOINTS[part]).id]
    env.data.qpos[adr] = fraction_to_q(env.model, part, fraction)
    import mujoco

    mujoco.mj_forward(env.model, env.data)


@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if t.part])
def test_articulated_success_fires_at_sixty_percent(name):
    task = TASKS[name]
    env = TabletopEnv(name)
    env.reset(seed=0)
    towards = 1 if task.goal > task.start else -1
    set_part(env, task.part, task.goal - towards * 0.02)
    assert not env.is_success()
    set_part(env, task.part, task.goal + towards * 0.02)
    assert env.is_success()
    assert abs(task.goal - task.start) >= 0.6 - 1e-9


def move_cube(env, colour, dx=0.0, dz=0.0):
    import mujoco

    adr = env.model.jnt_qposadr[env.model.joint(f"{colour}_cube_free").id]
    x0, y0, z0 = env.start_cubes[colour]
    env.data.qpos[adr:adr + 3] = [x0 + dx, y0, z0 + dz]
    mujoco.mj_forward(env.model, env.data)


@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if t.cube])
def test_movable_success_needs_five_centimetres_the_right_way(name):
    task = TASKS[name]
    env = TabletopEnv(name)
    env.reset(seed=0)
    if task.motion == "lift":
        move_cube(env, task.cube, dz=LIFT_M - 0.002)
        assert not env.is_success()
        move_cube(env, task.cube, dz=LIFT_M + 0.002)
        assert env.is_success()
    else:
        sign = -1 if task.motion == "left" else 1
        move_cube(env, task.cube, dx=sign * (PUSH_M - 0.002))
        assert not env.is_success()
        move_cube(env, task.cube, dx=-sign * (PUSH_M + 0.01))  # the wrong way
        assert not env.is_success()
        move_cube(env, task.cube, dx=sign * (PUSH_M + 0.002))
        assert env.is_success()
    other = next(c for c in ("red", "blue", "pink") if c != task.cube)
    move_cube(env, task.cube)
    move_cube(env, other, dx=0.2, dz=0.1)  # moving another cube does not count
    assert not env.is_success()


@pytest.mark.parametrize("ood", OOD_KINDS)
def test_layouts_are_reproducible(ood):
    env = TabletopEnv("lift-red", ood)
    a = [env.reset(seed=s)[1]["layout"] for s in range(5)]
    b = [env.reset(seed=s)[1]["layout"] for s in range(5)]
    assert a == b and len({json.dumps(x) for x in a}) == 5


def test_perturbations_are_really_out_of_distribution():
    base, pos = TabletopEnv("push-blue-left"), TabletopEnv("push-blue-left", "position")
    for s in range(10):
        base.reset(seed=s)
        assert in_training_range(base.layout)
        pos.reset(seed=s)
        assert not in_training_range(pos.layout)
        assert pos.layout.part_pos["drawer"][0] > 0 > base.layout.part_pos["drawer"][0]
    dis = TabletopEnv("lift-red", "distractor")
    dis.reset(seed=0)
    z = [dis.data.body(n).xpos[2] for n in ("green_cylinder", "yellow_sphere", "orange_box")]
    assert all(0.0 < v < 0.1 for v in z)
    base.reset(seed=0)
    assert base.data.body("green_cylinder").xpos[2] < PARKED_Z + 0.1
    app = TabletopEnv("lift-red", "appearance")
    app.reset(seed=0)
    base.reset(seed=0)
    assert not np.allclose(app.model.geom("red_cube").rgba, base.model.geom("red_cube").rgba)
    lift = TabletopEnv("lift-blue", "instruction")
    said = set()
    for s in range(12):
        _, info = lift.reset(seed=s)
        said.add(info["instruction"])
        if "most" in info["instruction"] or "middle" in info["instruction"]:
            xs = sorted(lift.layout.cubes, key=lambda c: lift.layout.cubes[c][0])
            where = {"leftmost": 0, "middle": 1, "rightmost": 2}[info["instruction"].split()[2]]
            assert xs[where] == "blue"
    assert any("most" in p or "middle" in p for p in said)
    assert not said & set(TASKS["lift-blue"].instructions)
    ins = TabletopEnv("open-drawer", "instruction")
    phrasings = {ins.reset(seed=s)[1]["instruction"] for s in range(10)}
    assert phrasings <= set(TASKS["open-drawer"].held_out)
    assert not phrasings & set(TASKS["open-drawer"].instructions)


def test_state_vector_layout():
    env = TabletopEnv("lift-pink")
    obs, _ = env.reset(seed=0)
    sl = state_slices()
    assert obs.shape == (sum(n for _, n in STATE_FIELDS),)
    assert np.allclose(obs[sl["tcp"]], env.tcp)
    assert np.allclose(obs[sl["cube_pos"]][6:9], env.data.body("pink_cube").xpos)
    assert obs[sl["part_state"]].min() >= 0 and obs[sl["part_state"]].max() <= 1


def test_bad_arguments():
    with pytest.raises(TabletopError, match="unknown tabletop task"):
        TabletopEnv("juggle")
    with pytest.raises(TabletopError, match="unknown perturbation"):
        TabletopEnv("lift-red", "weather")
    env = TabletopEnv("lift-red")
    env.reset(seed=0)
    with pytest.raises(TabletopError, match="4 finite numbers"):
        env.step(np.array([np.nan, 0, 0, 0]))


def box_distance(points, center, rot, half):
    """Distance of world points to the surface of an oriented box."""
    local = np.abs((points - center) @ rot)
    q = local - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(axis=1), 0)
    return np.abs(outside + inside)


def test_rgb_depth_segmentation_agree():
    env = TabletopEnv("lift-red")
    env.reset(seed=0)
    cams = env.cameras(("front", "overhead"), 224, 224)
    views = cams.render(env.data)
    labels = env.geom_labels()
    assert {"red cube", "blue cube", "pink cube", "drawer", "window", "button box",
            "lever"} <= set(labels.values())
    for colour, rgb_index in (("red", 0), ("blue", 2)):
        gid = env.model.geom(f"{colour}_cube").id
        center = env.data.geom(f"{colour}_cube").xpos.copy()
        rot = env.data.geom(f"{colour}_cube").xmat.reshape(3, 3)
        assert (views["overhead"].segmentation == gid).sum() >= 4  # the arm may hide it in front
        for view in views.values():
            mask = view.segmentation == gid
            if mask.sum() < 4:
                continue
            pts = backproject(view.depth, view.intrinsics, view.cam_to_world, mask)
            err = box_distance(pts, center, rot, np.full(3, CUBE_HALF))
            assert np.percentile(err, 90) < 0.01, (colour, view.name)
            u, v = project(center[None], view.intrinsics, view.cam_to_world)[0]
            assert mask[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].any()
            colour_mean = view.rgb[mask].mean(axis=0)
            assert colour_mean.argmax() == rgb_index, (colour, view.name, colour_mean)
    cams.close()


def test_cli_lists_and_collects(tmp_path):
    run = subprocess.run([sys.executable, "-m", "vls.cli", "tasks", "--suite", "tabletop",
                          "--json"], capture_output=True, text=True, timeout=120)
    out = json.loads(run.stdout)
    assert out["suite"] == "tabletop" and len(out["tasks"]) == len(TASKS)
    run = subprocess.run([sys.executable, "-m", "vls.cli", "collect", "--suite", "tabletop",
                          "--tasks", "press-button", "--episodes", "1", "--ood", "distractor",
                          "--out", str(tmp_path), "--json"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["tasks"] == {"press-button": {"episodes": 1, "success": 1}}
