"""steer(): identity with the unsteered sampler, and each term switched on actually acting."""

import pytest
import torch

from tests.conftest import SAMPLERS, gen, make_policy, reach_reward
from vls.policies import DiffusionPolicy, make_scheduler
from vls.policies.analytic import GaussianMixture, MixtureEpsilonNetwork
from vls.steering import SteeringError, preset, steer

STOCHASTIC = ["ddpm", "ddim-eta", "flow-eta"]


@pytest.mark.parametrize("batch", [1, 8])
def test_guidance_off_is_the_unsteered_sampler_bit_for_bit(policy, batch):
    res = steer(policy, None, reach_reward(), preset("base", particles=batch), gen(7))
    expected = policy.sample(None, batch, gen(7))
    assert torch.equal(res.particles, expected)
    if batch == 1:
        assert torch.equal(res.chunk, expected[0])
    assert res.denoiser_calls == policy.num_steps


def test_identity_holds_with_a_condition():
    policy = make_policy("ddim-eta", cond_dim=4)
    cond = policy.encode(torch.arange(4.0))
    res = steer(policy, cond, reach_reward(), preset("base"), gen(2))
    assert torch.equal(res.chunk, policy.sample(cond, 1, gen(2))[0])


def mean_reward(policy, cfg, seeds=range(4)):
    reward = reach_reward()
    return torch.stack([steer(policy, None, reward, cfg, gen(s)).rewards.mean()
                        for s in seeds]).mean().item()


@pytest.mark.parametrize("kind", SAMPLERS)
@pytest.mark.parametrize("target", ["x0", "x0-backprop", "noisy"])
def test_guidance_raises_the_mean_reward(kind, target):
    policy = make_policy(kind)
    off = preset("base", particles=8)
    on = off.replace(guidance_scale=1.0, gradient_target=target.split("-")[0],
                     backprop_denoiser=target.endswith("backprop"))
    r_off, r_on = mean_reward(policy, off), mean_reward(policy, on)
    assert r_on > r_off + 0.05, (r_off, r_on)


@pytest.mark.parametrize("kind", SAMPLERS)
def test_full_vls_preset_beats_unguided_samples(kind):
    policy = make_policy(kind)
    cfg = preset("vls", particles=8)
    if kind in ("ddim", "flow"):  # deterministic: FK is refused (tested below)
        cfg = cfg.replace(fk=False)
    assert mean_reward(policy, cfg) > mean_reward(policy, preset("base", particles=8)) + 0.05


def test_guidance_window_and_scale_override():
    policy = make_policy("ddim")
    cfg = preset("base", particles=2, guidance_scale=1.0, guidance_window=(0.5, 1.0))
    res = steer(policy, None, reach_reward(), cfg, gen(0))
    assert res.trace_dict()["guided"] == [False] * 3 + [True] * 3
    zero = steer(policy, None, reach_reward(), cfg, gen(0), guidance_scale=0.0)
    assert torch.equal(zero.particles, policy.sample(None, 2, gen(0)))
    with pytest.raises(SteeringError, match="guidance_scale"):
        steer(policy, None, reach_reward(), cfg, gen(0), guidance_scale=-1.0)


def test_inner_mcmc_runs_m_denoiser_calls_per_guided_level():
    policy = make_policy("ddim")
    cfg = preset("base", particles=4, guidance_scale=1.0, mcmc_steps=4,
                 guidance_window=(0.0, 0.5))
    res = steer(policy, None, reach_reward(), cfg, gen(0))
    assert res.trace_dict()["mcmc"] == [4, 4, 4, 1, 1, 1]
    assert res.denoiser_calls == 3 * 4 + 3
    one = steer(policy, None, reach_reward(), cfg.replace(mcmc_steps=1), gen(0))
    assert one.denoiser_calls == 6
    assert not torch.equal(res.particles, one.particles)


def test_inner_mcmc_refines_at_low_noise():
    """Exact two-mode policy, guidance in the late half: extra guided updates per level (each
    re-noised back to the level) move more particles to the rewarded mode than one update.
    (At high noise the re-noising forgets earlier levels' pushes, so the tilt is weaker there.)"""
    mix = GaussianMixture([[[-1.0, 0.0]], [[1.0, 0.0]]], [0.2, 0.2], [0.8, 0.2])
    sched = make_scheduler("ddpm", clip_sample=False)
    policy = DiffusionPolicy(MixtureEpsilonNetwork(mix, sched.alphas_cumprod), sched, 10, 1, 2)
    cfg = preset("base", particles=4000, guidance_scale=0.3, guidance_window=(0.5, 1.0))

    def right(c):
        x = steer(policy, None, lambda a: torch.sigmoid(4 * a[:, 0, 0]), c, gen(0)).particles
        return (x[:, 0, 0] > 0).float().mean().item()

    assert right(cfg.replace(mcmc_steps=4)) > right(cfg) + 0.03  # measured 0.258 vs 0.202


def test_mcmc_default_is_four_for_diffusion_and_one_for_flow():
    cfg = preset("vls", particles=4, fk=False)
    assert steer(make_policy("ddim"), None, reach_reward(), cfg, gen(0)).denoiser_calls == 24
    assert steer(make_policy("flow"), None, reach_reward(), cfg, gen(0)).denoiser_calls == 6


@pytest.mark.parametrize("kind", ["ddim", "flow"])
def test_fk_on_a_deterministic_sampler_is_refused(kind):
    cfg = preset("base", particles=8, fk=True)
    with pytest.raises(SteeringError, match="stochastic sampler"):
        steer(make_policy(kind), None, reach_reward(), cfg, gen(0))
    # inner MCMC re-noises, which gives resampled copies their own futures
    steer(make_policy(kind), None, reach_reward(), cfg.replace(guidance_scale=1.0, mcmc_steps=2),
          gen(0))


@pytest.mark.parametrize("kind", STOCHASTIC)
def test_fk_resamples_and_records_ess(kind):
    policy = make_policy(kind)
    cfg = preset("base", particles=16, fk=True, fk_lambda=20.0)
    res = steer(policy, None, reach_reward(), cfg, gen(0))
    tr = res.trace_dict()
    assert all(tr["resampled"])
    assert all(1.0 <= e <= 16.0 for e in tr["ess"]) and min(tr["ess"]) < 16.0
    # FK alone (no gradient) raises the reward over the same batch without it
    assert mean_reward(policy, cfg) > mean_reward(policy, cfg.replace(fk=False)) + 0.05


def test_fk_interval_and_ess_threshold_schedule():
    policy = make_policy("ddpm")
    cfg = preset("base", particles=16, fk=True, fk_interval=3)
    assert steer(policy, None, reach_reward(), cfg, gen(0)).trace_dict()["resampled"] == [
        False, False, True, False, False, True]
    only_ess = cfg.replace(fk_interval=0, fk_ess_threshold=0.5, fk_lambda=50.0)
    tr = steer(policy, None, reach_reward(), only_ess, gen(0)).trace_dict()
    assert tr["resampled"] == [e < 8.0 for e in tr["ess"]]


def test_fk_with_one_particle_is_a_no_op():
    policy = make_policy("ddpm")
    res = steer(policy, None, reach_reward(), preset("base", fk=True), gen(4))
    assert torch.equal(res.chunk, policy.sample(None, 1, gen(4))[0])


def test_selection_best_and_sample():
    policy = make_policy("ddpm")
    res = steer(policy, None, reach_reward(), preset("vls", particles=8), gen(0))
    assert res.index == int(res.rewards.argmax())
    assert torch.equal(res.chunk, res.particles[res.index])
    assert torch.allclose(res.log_weights.exp().sum(), torch.tensor(1.0).double())
    picks = {steer(policy, None, reach_reward(), preset("vls", particles=8, selection="sample"),
                   gen(s)).index for s in range(12)}
    assert len(picks) > 1


def test_trace_has_one_record_per_level():
    policy = make_policy("ddpm")
    res = steer(policy, None, reach_reward(), preset("vls", particles=4), gen(0))
    tr = res.trace_dict()
    assert tr["step"] == list(range(policy.num_steps))
    assert all(v >= 0 for v in tr["spread"]) and all(tr["guided"])
    assert all(g > 0 for g in tr["grad_rms"])
