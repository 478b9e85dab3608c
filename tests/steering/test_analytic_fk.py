"""FK resampling on an exact two-mode policy targets p(x) * exp(lambda R(x)).

The "policy" is a 2-D Gaussian mixture whose denoiser is the exact epsilon / velocity
(`vls.policies.analytic`). With the telescoping `diff` potential, the weighted particles after FK
alone are a self-normalised estimate of the tilted distribution p(x) exp(lambda R(x)) / Z; without
FK they are samples of p. Tolerances: 0.035 in mode fraction, from 4000 particles (binomial sd
about 0.007), the samplers' discretisation error (about 0.01 at 50 steps), and the weights' spread;
measured deviations were at most 0.02 over six seeds.
"""

import functools

import pytest
import torch

from tests.conftest import gen
from vls.policies import DiffusionPolicy, FlowMatchingPolicy, make_scheduler
from vls.policies.analytic import GaussianMixture, MixtureEpsilonNetwork, MixtureVelocityNetwork
from vls.steering import preset, steer

MIX = GaussianMixture([[[-2.0, 0.0]], [[2.0, 0.0]]], [0.5, 0.5], [0.7, 0.3])
LAM = 2.0
TOL = 0.035


def reward(chunk):  # [B, 1, 2] -> [B] in (0, 1): favours the right-hand mode
    return torch.sigmoid(2.0 * chunk[:, 0, 0])


@functools.cache
def tilted_right_fraction(n=400_000):
    """Mode fraction of p(x) exp(lambda R(x)), by Monte Carlo from the exact mixture."""
    x, m = MIX.sample(n, gen(123))
    w = torch.exp(LAM * reward(x.float()).double())
    return float((w * (m == 1)).sum() / w.sum())


def policies():
    sched = make_scheduler("ddpm", clip_sample=False)
    return {
        "ddpm": DiffusionPolicy(MixtureEpsilonNetwork(MIX, sched.alphas_cumprod), sched, 50, 1, 2),
        "flow-eta": FlowMatchingPolicy(MixtureVelocityNetwork(MIX), 50, 1, 2, eta=1.0),
    }


FK_ONLY = preset("base", particles=4000, fk=True, fk_potential="diff", fk_lambda=LAM,
                 fk_interval=10, fk_ess_threshold=0.5, fk_resampler="systematic")


def weighted_right(res):
    w = res.log_weights.exp()
    return float((w * (res.particles[:, 0, 0] > 0).double()).sum())


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ddpm", "flow-eta"])
def test_fk_alone_matches_the_tilted_distribution(name):
    policy = policies()[name]
    target = tilted_right_fraction()
    assert 0.65 < target < 0.8  # the tilt flips the majority mode (0.3 -> about 0.73)
    res = steer(policy, None, reward, FK_ONLY, gen(0))
    assert any(res.trace_dict()["resampled"])
    assert abs(weighted_right(res) - target) < TOL


@pytest.mark.slow
def test_the_papers_potential_tilts_harder_than_the_target():
    """G = exp(R) at every level (the paper's choice) compounds: not p * exp(lambda R)."""
    cfg = FK_ONLY.replace(fk_potential="current", fk_interval=1)
    res = steer(policies()["ddpm"], None, reward, cfg, gen(0))
    assert weighted_right(res) > tilted_right_fraction() + 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ddpm", "flow-eta"])
def test_without_fk_the_batch_samples_the_policy(name):
    res = steer(policies()[name], None, reward, FK_ONLY.replace(fk=False), gen(0))
    assert torch.allclose(res.log_weights.exp(), torch.full((4000,), 1 / 4000).double())
    assert abs(weighted_right(res) - 0.3) < TOL


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ddpm", "flow-eta"])
def test_gradient_term_raises_the_reward_further(name):
    policy = policies()[name]

    def weighted_reward(cfg):
        res = steer(policy, None, reward, cfg, gen(0))
        return float((res.log_weights.exp() * res.rewards.double()).sum())

    assert weighted_reward(FK_ONLY.replace(guidance_scale=0.5)) > weighted_reward(FK_ONLY) + 0.05
