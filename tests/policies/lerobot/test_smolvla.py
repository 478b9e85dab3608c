"""LeRobot SmolVLA (tiny random VLM built offline) steered in place."""

import pytest
import torch

from tests.policies.lerobot import helpers
from tests.policies.lerobot.helpers import (
    reach,
    smolvla_observation,
    smolvla_policy,
    tiny_vlm,
    vlr,
    vsl,
)
from vls.policies.base import DenoisingPolicy, PolicyError
from vls.steering import preset


@pytest.fixture(scope="module")
def vlm_dir(tmp_path_factory):
    return tiny_vlm(tmp_path_factory.mktemp("smolvlm"))


@pytest.fixture
def smolvla(vlm_dir):
    return smolvla_policy(vlm_dir)


rollout = helpers.flow_rollout


def test_smolvla_guidance_off_one_particle_is_lerobots_select_action(smolvla):
    policy, pre, post = smolvla
    expected = rollout(policy, pre, post)  # 9 actions: 3 chunks of 4
    steering = vsl.attach(policy, reach, preset("base"), postprocessor=post)
    got = rollout(policy, pre, post)
    assert steering.chunks == 3
    steering.detach()
    assert torch.equal(got, expected)


def test_smolvla_the_view_follows_lerobots_flow_convention(smolvla):
    policy, _, _ = smolvla
    view = vlr.make_view(policy)
    assert isinstance(view, DenoisingPolicy) and view.time_convention == "flow-pi0"
    assert (view.horizon, view.action_dim, view.num_steps) == (8, 8, 5)  # padded to max dim 8
    assert [view.t(i) for i in range(6)] == [1.0 + i * (-1.0 / 5) for i in range(5)] + [0.0]
    assert view.units(None).to_real(torch.zeros(2, 8, 8)).shape == (2, 8, 3)  # padding removed


def test_smolvla_the_prefix_is_computed_once_and_shared_by_the_particles(smolvla):
    policy, pre, post = smolvla
    model = policy.model
    prefixes, calls = [], []

    def embed_prefix(*a, **k):
        prefixes.append(1)
        return type(model).embed_prefix(model, *a, **k)

    def denoise_step(**k):
        calls.append((k["x_t"].shape[0], k["prefix_pad_masks"].shape[0],
                      k["prefix_pad_masks"].stride(0),
                      k["past_key_values"].layers[0].keys.shape[0]))
        return type(model).denoise_step(model, **k)

    model.embed_prefix, model.denoise_step = embed_prefix, denoise_step
    try:
        steering = vsl.attach(policy, reach, preset("base", particles=8, guidance_scale=1.0,
                                                     mcmc_steps=2), postprocessor=post)
        policy.reset()
        policy.select_action(pre(smolvla_observation(0)))
        steering.detach()
    finally:
        del model.embed_prefix, model.denoise_step
    assert len(prefixes) == 1  # one VLM prefix pass for 8 particles x 10 denoiser calls
    assert len(calls) == steering.last_results[0].denoiser_calls == 10
    # the batch-1 prefix masks as views; transformers' KV cache repeated over the 8 particles
    assert all(c == (8, 8, 0, 8) for c in calls)


def mean_final_reward(policy, pre, post, config, eta=0.0):
    return helpers.mean_final_reward(policy, pre, post, config, reach, smolvla_observation, eta=eta)


def test_smolvla_guidance_raises_the_reward(smolvla):
    policy, pre, post = smolvla
    off = preset("base", particles=8)
    r_off = mean_final_reward(policy, pre, post, off)
    r_on = mean_final_reward(policy, pre, post, off.replace(guidance_scale=1.0))
    assert r_on > r_off + 0.05, (r_off, r_on)


def test_smolvla_fk_resamples_with_the_stochastic_variant(smolvla):
    policy, pre, post = smolvla
    cfg = preset("base", particles=16, fk=True, fk_lambda=20.0)
    with pytest.raises(Exception, match="stochastic sampler"):  # LeRobot's Euler ODE
        mean_final_reward(policy, pre, post, cfg)
    steering = vsl.attach(policy, reach, cfg, postprocessor=post, eta=0.7)
    policy.reset()
    torch.manual_seed(0)
    policy.select_action(pre(smolvla_observation(0)))
    trace = steering.last_results[0].trace_dict()
    steering.detach()
    assert all(trace["resampled"]) and min(trace["ess"]) < 16.0
    r_fk = mean_final_reward(policy, pre, post, cfg, eta=0.7)
    assert r_fk > mean_final_reward(policy, pre, post, cfg.replace(fk=False), eta=0.7) + 0.05


def test_smolvla_a_batch_of_observations_gets_one_steering_each(smolvla):
    policy, pre, post = smolvla
    steering = vsl.attach(policy, reach, preset("vls", particles=4, fk=False),
                          postprocessor=post)
    policy.reset()
    action = post(policy.select_action(pre(smolvla_observation(0, batch=2))))
    assert action.shape == (2, 3) and len(steering.last_results) == 2
    assert steering.last_results[0].denoiser_calls == 5  # M = 1 for flow
    steering.detach()


def test_smolvla_detach_restores_the_policy_exactly(smolvla):
    policy, pre, post = smolvla
    model = policy.model
    attrs = dict(model.__dict__)
    before = rollout(policy, pre, post, steps=5)
    with vsl.attach(policy, reach, preset("base", particles=4, guidance_scale=1.0),
                    postprocessor=post):
        steered = rollout(policy, pre, post, steps=5)
    assert model.__dict__.keys() == attrs.keys()
    assert all(model.__dict__[k] is v for k, v in attrs.items())
    assert torch.equal(rollout(policy, pre, post, steps=5), before)
    assert not torch.equal(steered, before)


def test_smolvla_noise_is_refused(smolvla):
    policy, pre, post = smolvla
    steering = vsl.attach(policy, reach, preset("base"), postprocessor=post)
    policy.reset()
    batch = pre(smolvla_observation(0))
    with pytest.raises(PolicyError, match="noise"):
        policy.select_action(batch, noise=torch.zeros(1, 8, 8))
    steering.detach()
