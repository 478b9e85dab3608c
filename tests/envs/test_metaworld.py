"""Meta-World under position shifts: experts, success flags, layouts, cameras."""

import numpy as np
import pytest

pytest.importorskip("metaworld")

from vls.envs.metaworld import TASKS, EnvError, MetaWorldEnv
from vls.envs.rendering import backproject, project


def rollout(env, seed):
    obs, _ = env.reset(seed=seed)
    policy = env.expert(seed=seed)
    for _ in range(env.task.max_steps):
        obs, _, success, truncated, _ = env.step(policy.get_action(obs))
        if success or truncated:
            return success
    return False


@pytest.mark.parametrize("ood", ["none", "position"])
@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_succeeds(name, ood):
    env = MetaWorldEnv(name, ood)
    assert all(rollout(env, seed) for seed in (0, 1))


@pytest.mark.parametrize("name", sorted(TASKS))
def test_success_flag_is_off_until_the_task_is_done(name):
    env = MetaWorldEnv(name)
    env.reset(seed=3)
    for _ in range(5):  # holding still does not count
        _, _, success, _, info = env.step(np.zeros(4))
        assert not success and not info["success"]


@pytest.mark.parametrize("name", sorted(TASKS))
def test_layouts_are_reproducible_and_really_shifted(name):
    env, ood = MetaWorldEnv(name), MetaWorldEnv(name, "position")
    seeds = range(8)
    layouts = [ood.reset(seed=s)[1]["layout"] for s in seeds]
    assert layouts == [ood.reset(seed=s)[1]["layout"] for s in seeds]
    assert len({tuple(v) for v in layouts}) == len(layouts)
    for s in seeds:
        env.reset(seed=s)
        assert env.in_training_range()
        ood.reset(seed=s)
        assert not ood.in_training_range()
        lo, hi = TASKS[name].shift
        assert lo - 1e-9 <= abs(ood.layout[0]) <= hi + 1e-9


@pytest.mark.parametrize("name", ["push", "pick-place", "reach"])
def test_shifted_goals_are_not_clipped(name):
    env = MetaWorldEnv(name, "position")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(4))
    assert np.allclose(obs[-3:], env.env._target_pos, atol=1e-6)
    assert abs(obs[-3]) > 0.1  # outside the training range, and still in the observation


def test_unknown_names_are_errors():
    with pytest.raises(EnvError, match="unknown metaworld task"):
        MetaWorldEnv("juggle")
    with pytest.raises(EnvError, match="unknown perturbation"):
        MetaWorldEnv("push", "appearance")


def cylinder_distance(points, center, rot, radius, half_height):
    """Distance of world points to the surface of a capped cylinder (geom frame z = axis)."""
    local = (points - center) @ rot
    dr = np.linalg.norm(local[:, :2], axis=1) - radius
    dz = np.abs(local[:, 2]) - half_height
    outside = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
    inside = np.minimum(np.maximum(dr, dz), 0)
    return np.abs(outside + inside)


def test_depth_segmentation_and_rgb_agree():
    env = MetaWorldEnv("pick-place")
    env.reset(seed=0)
    cams = env.cameras(("corner2", "topview"), 224, 224)
    views = cams.render(env.data)
    geom = env.model.geom("objGeom")
    center = env.data.geom("objGeom").xpos.copy()
    rot = env.data.geom("objGeom").xmat.reshape(3, 3)
    for view in views.values():
        assert view.rgb.shape == (224, 224, 3) and view.depth.shape == (224, 224)
        mask = view.segmentation == geom.id
        assert mask.sum() >= 10, view.name
        pts = backproject(view.depth, view.intrinsics, view.cam_to_world, mask)
        err = cylinder_distance(pts, center, rot, geom.size[0], geom.size[1])
        assert np.median(err) < 0.005 and np.percentile(err, 90) < 0.01, view.name
        # the object's centre projects into its own mask, and the mask is the puck's red
        u, v = project(center[None], view.intrinsics, view.cam_to_world)[0]
        near = mask[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4]
        assert near.any(), view.name
        colour = view.rgb[mask].mean(axis=0)
        assert colour[0] > colour[1] + 20 and colour[0] > colour[2] + 20, view.name
    cams.close()
