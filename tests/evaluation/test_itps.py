"""The ITPS baseline: its cost, its sampler, its release, its episode rows."""

import pytest
import torch

pytest.importorskip("mujoco")

from vls.evaluation.episode import EpisodeSpec, action_space, run_episode
from vls.evaluation.itps import itps_sample, path_cost
from vls.training import checkpoint


def test_the_guided_sampler_brings_the_path_to_the_user_s_point():
    ckpt = checkpoint.load("tabletop-play-diffusion")
    space = action_space("tabletop", ckpt)
    policy = ckpt.policy()
    cond = torch.zeros(1, ckpt.config.n_obs * ckpt.config.obs_dim)
    hand = torch.tensor([0.0, 0.5, 0.2])
    goal = torch.tensor([[0.08, 0.58, 0.12]])
    cost = path_cost(space, hand, goal)
    g = torch.Generator()
    free = itps_sample(policy, cond, cost, 8, 0.0, 1, g.manual_seed(0))
    guided = itps_sample(policy, cond, cost, 8, 60.0 / 16, 4, g.manual_seed(0))
    assert cost(guided).mean() < 0.75 * cost(free).mean()
    with torch.no_grad():  # ratio 0 and one pass is the policy's own sampler
        assert torch.allclose(free, policy.sample(cond, 8, g.manual_seed(0)))


@pytest.mark.parametrize("method", ["itps", "itps-b10"])
def test_itps_episode_guides_then_releases(method):
    rec = run_episode(EpisodeSpec("tabletop", "open-drawer", "position", 2, method,
                                  "tabletop-play-diffusion", max_steps=96), trace=True)
    rows = rec["trace"]
    assert rows[0]["guided"] and rows[0]["particles"] == (10 if method == "itps-b10" else 1)
    released = [i for i, r in enumerate(rows) if not r["guided"]]
    # once let go, never guided again
    assert all(not r["guided"] for r in rows[released[0]:]) if released else True
