"""LeRobot DiffusionPolicy steered in place: identity, guidance, FK, real units, detach."""

import pytest
import torch

from tests.policies.lerobot import helpers
from tests.policies.lerobot.helpers import diffusion_observation, diffusion_policy, vlr, vsl
from vls.policies.base import DenoisingPolicy, PolicyError
from vls.steering import preset

# real units: the stats map [-1, 1] to [-2, 2] x [0, 1] x [5, 6]
TARGET = torch.tensor([1.5, 0.9, 5.9])


def reach(actions):
    """exp(-mean squared distance to TARGET) over the chunk, [B]: in (0, 1]."""
    return torch.exp(-(actions - TARGET).pow(2).sum(-1).mean(-1))


def rollout(policy, pre, post, steps=20, seed=3):
    """What a LeRobot user runs: reset, seed, select_action through the processors."""
    policy.reset()
    torch.manual_seed(seed)
    return torch.stack([post(policy.select_action(pre(diffusion_observation(k))))
                        for k in range(steps)])


@pytest.mark.parametrize("scheduler", ["DDIM", "DDPM"])
def test_diffusion_guidance_off_one_particle_is_lerobots_select_action(scheduler):
    policy, pre, post = diffusion_policy(scheduler)
    expected = rollout(policy, pre, post)  # 20 actions: 3 chunks (8 executed each), 2 refills
    steering = vsl.attach(policy, reach, preset("base"), postprocessor=post)
    got = rollout(policy, pre, post)
    assert steering.chunks == 3  # LeRobot's action queue still decides when to sample
    steering.detach()
    assert torch.equal(got, expected)


def test_diffusion_the_view_is_a_denoising_policy_with_lerobots_schedule():
    policy, _, _ = diffusion_policy("DDIM", steps=8)
    view = vlr.make_view(policy)
    assert isinstance(view, DenoisingPolicy) and isinstance(view, vlr.LeRobotDiffusion)
    assert (view.horizon, view.action_dim, view.num_steps) == (16, 3, 8)
    assert not view.stochastic and vlr.make_view(policy, eta=0.5).stochastic
    scheduler = policy.diffusion.noise_scheduler
    scheduler.set_timesteps(8)
    assert [view.timestep(i) for i in range(8)] == [int(t) for t in scheduler.timesteps]


def test_diffusion_the_reward_sees_real_units_from_the_current_step():
    policy, pre, post = diffusion_policy("DDIM")
    seen = []

    def record(actions):
        seen.append(actions.detach().clone())
        return reach(actions)

    vsl.attach(policy, record, preset("base"), postprocessor=post)
    policy.reset()
    torch.manual_seed(0)
    executed = torch.cat([post(policy.select_action(pre(diffusion_observation(k))))
                          for k in range(8)])
    final = seen[-1][0]  # the last reward call is on the final chunk
    assert final.shape == (16 - 2 + 1, 3)  # horizon - n_obs_steps + 1 steps, 3 real dims
    assert torch.allclose(final[:8], executed, atol=1e-6)
    lo, hi = torch.tensor([-2.0, 0.0, 5.0]), torch.tensor([2.0, 1.0, 6.0])
    assert ((final >= lo - 1e-5) & (final <= hi + 1e-5)).all()  # clipped x0 -> the stats' range


def mean_final_reward(policy, pre, post, config, eta=0.0):
    return helpers.mean_final_reward(policy, pre, post, config, reach, diffusion_observation,
                                     eta=eta)


@pytest.mark.parametrize("scheduler", ["DDIM", "DDPM"])
def test_diffusion_guidance_raises_the_reward(scheduler):
    policy, pre, post = diffusion_policy(scheduler)
    off = preset("base", particles=8)
    r_off = mean_final_reward(policy, pre, post, off)
    r_on = mean_final_reward(policy, pre, post, off.replace(guidance_scale=1.0))
    assert r_on > r_off + 0.05, (r_off, r_on)


@pytest.mark.parametrize(("scheduler", "eta"), [("DDIM", 0.5), ("DDPM", 0.0)])
def test_diffusion_fk_resamples_with_the_stochastic_variant(scheduler, eta):
    policy, pre, post = diffusion_policy(scheduler)
    cfg = preset("base", particles=16, fk=True, fk_lambda=20.0)
    steering = vsl.attach(policy, reach, cfg, postprocessor=post, eta=eta)
    policy.reset()
    torch.manual_seed(0)
    policy.select_action(pre(diffusion_observation(0)))
    trace = steering.last_results[0].trace_dict()
    steering.detach()
    assert all(trace["resampled"]) and min(trace["ess"]) < 16.0
    r_fk = mean_final_reward(policy, pre, post, cfg, eta=eta)
    assert r_fk > mean_final_reward(policy, pre, post, cfg.replace(fk=False), eta=eta) + 0.05


def test_diffusion_fk_on_lerobots_deterministic_ddim_is_refused():
    policy, pre, post = diffusion_policy("DDIM")
    vsl.attach(policy, reach, preset("base", particles=4, fk=True), postprocessor=post)
    with pytest.raises(Exception, match="stochastic sampler"):
        policy.select_action(pre(diffusion_observation(0)))


def test_diffusion_full_preset_and_a_batch_of_observations():
    policy, pre, post = diffusion_policy("DDPM")
    steering = vsl.attach(policy, reach, preset("vls", particles=4), postprocessor=post)
    obs = {k: torch.cat([v, -v]) for k, v in diffusion_observation(0).items()}
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (2, 3) and len(steering.last_results) == 2
    assert steering.last_results[0].denoiser_calls == 4 * 8  # inner MCMC M = 4 for diffusion


def test_diffusion_detach_restores_the_policy_exactly():
    policy, pre, post = diffusion_policy("DDPM")
    model = policy.diffusion
    attrs = dict(model.__dict__)
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    scheduler = model.noise_scheduler
    before = rollout(policy, pre, post, steps=10)
    with vsl.attach(policy, reach, preset("vls", particles=4), postprocessor=post) as steering:
        assert "conditional_sample" in model.__dict__
        steered = rollout(policy, pre, post, steps=10)
        with pytest.raises(PolicyError, match="already has a steering"):
            vsl.attach(policy, reach, preset("base"), postprocessor=post)
    assert not steering.attached
    assert model.__dict__.keys() == attrs.keys()
    assert all(model.__dict__[k] is v for k, v in attrs.items())
    assert model.noise_scheduler is scheduler
    assert all(torch.equal(v, state[k]) for k, v in policy.state_dict().items())
    assert torch.equal(rollout(policy, pre, post, steps=10), before)
    assert not torch.equal(steered, before)
    steering.detach()  # a second detach is a no-op


def test_diffusion_bad_uses_are_refused():
    policy, pre, post = diffusion_policy("DDIM")
    with pytest.raises(PolicyError, match="SteeringConfig"):
        vsl.attach(policy, reach, {"particles": 4}, postprocessor=post)
    with pytest.raises(PolicyError, match="not a supported LeRobot policy"):
        vsl.attach(torch.nn.Linear(2, 2), reach, preset("base"), postprocessor=post)
    vsl.attach(policy, reach, preset("base"), postprocessor=post)
    batch = pre(diffusion_observation(0))
    policy.reset()
    with pytest.raises(PolicyError, match="noise"):
        policy.select_action(batch, noise=torch.zeros(1, 16, 3))


def test_diffusion_without_a_postprocessor_the_reward_sees_the_policys_own_units():
    policy, pre, _ = diffusion_policy("DDIM")
    seen = []
    vsl.attach(policy, lambda a: (seen.append(a.detach()), reach(a))[1], preset("base"),
               postprocessor=None)
    policy.reset()
    policy.select_action(pre(diffusion_observation(0)))
    assert seen[-1].shape == (1, 15, 3) and seen[-1].abs().max() <= 1.0 + 1e-6  # clip range
    with pytest.raises(PolicyError, match="processor pipeline"):
        vsl.attach(diffusion_policy("DDIM")[0], reach, preset("base"), postprocessor=object())


def test_diffusion_the_view_drives_steer_directly_like_generate_actions():
    from vls.steering import steer

    policy, pre, _ = diffusion_policy("DDPM")
    obs = pre(diffusion_observation(0))
    batch = {k: torch.stack([obs[k], obs[k]], dim=1)  # the 2-step observation window
             for k in ("observation.state", "observation.environment_state")}
    torch.manual_seed(5)
    expected = policy.diffusion.generate_actions(batch)  # [1, 8, 3]: n_action_steps from now
    view = vlr.make_view(policy)
    torch.manual_seed(5)
    res = steer(view, view.encode(batch), reach, preset("base"))
    assert torch.equal(res.chunk[1:9], expected[0])
