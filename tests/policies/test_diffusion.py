import math

import pytest
import torch
from diffusers import DDIMScheduler

from tests.conftest import D, T, gen, make_policy
from vls.policies import DiffusionPolicy, PolicyError, make_scheduler
from vls.policies.analytic import GaussianMixture, MixtureEpsilonNetwork


def hand_written_loop(policy, batch, seed):
    """What a diffusion-policy user runs with diffusers (LeRobot's conditional_sample)."""
    sched = make_scheduler("ddim" if policy.is_ddim else "ddpm")
    sched.set_timesteps(policy.num_steps)
    g = gen(seed)
    x = torch.randn((batch, T, D), generator=g)
    with torch.no_grad():
        for t in sched.timesteps:
            eps = policy.network(x, torch.full((batch,), float(t)), None)
            kw = {"eta": policy.eta} if policy.is_ddim else {}
            x = sched.step(eps, t, x, generator=g, **kw).prev_sample
    return x


@pytest.mark.parametrize("kind", ["ddpm", "ddim", "ddim-eta"])
@pytest.mark.parametrize("steps", [6, 10])
def test_unsteered_sampler_is_the_plain_diffusers_loop(kind, steps):
    """At 10 of 100 steps trailing spacing is uniform and diffusers' own loop is right for both
    schedulers; at 6 DDPM still is, while DDIMScheduler.step would land on t - 100 // 6 instead
    of the next listed timestep, so vls's DDIM runs its own update there (test_spacing.py)."""
    policy = make_policy(kind, steps=steps)
    same = torch.equal(policy.sample(None, 4, gen(3)), hand_written_loop(policy, 4, 3))
    assert same == (kind == "ddpm" or steps == 10)


def test_stochastic_flags_and_determinism():
    assert make_policy("ddpm").stochastic and make_policy("ddim-eta").stochastic
    ddim = make_policy("ddim")
    assert not ddim.stochastic
    assert torch.equal(ddim.sample(None, 2, gen(0)), ddim.sample(None, 2, gen(0)))


def test_predict_x0_matches_the_scheduler_and_the_formula():
    policy = make_policy("ddim")
    x, eps = torch.randn(2, T, D), 0.3 * torch.randn(2, T, D)
    i = 2
    a = policy.abar(i)
    expected = ((x - math.sqrt(1 - a) * eps) / math.sqrt(a)).clamp(-1, 1)
    assert torch.allclose(policy.predict_x0(x, eps, i), expected)
    out = policy.scheduler.step(eps, policy.timestep(i), x, eta=0.0)
    assert torch.allclose(policy.predict_x0(x, eps, i), out.pred_original_sample, atol=1e-6)


def test_guided_epsilon_follows_the_paper_without_clipping():
    sched = make_scheduler("ddim", clip_sample=False)
    policy = DiffusionPolicy(make_policy("ddim").network, sched, 6, T, D)
    x, eps, g = torch.randn(1, T, D), torch.randn(1, T, D), torch.randn(1, T, D)
    a = policy.abar(1)
    # eps_hat = eps - lambda sqrt(1 - abar) g
    assert torch.allclose(policy.guide(x, eps, g, 0.7, 1), eps - 0.7 * math.sqrt(1 - a) * g)


def test_guided_epsilon_with_clipping_keeps_ddim_ascending():
    """Once x0_hat saturates, the guided DDIM step must still move x along +g."""
    policy = make_policy("ddim")
    i = 0
    x, eps = torch.randn(1, T, D), torch.zeros(1, T, D)
    g = torch.ones(1, T, D)
    plain = policy.step(x, eps, i, None)
    guided = policy.step(x, policy.guide(x, eps, g, 5.0, i), i, None)
    assert ((guided - plain) * g).sum() > 0
    x0 = policy.predict_x0(x, policy.guide(x, eps, g, 5.0, i), i)
    assert x0.abs().max() <= 1.0


def test_renoise_is_the_forward_transition():
    """Data at 0: x at level i+1 ~ N(0, 1 - abar_next); renoised to level i ~ N(0, 1 - abar_i)."""
    policy = make_policy("ddpm")
    i = 2
    a, a_next = policy.abar(i), policy._abar_next[i]
    x_next = math.sqrt(1 - a_next) * torch.randn(20000, T, D, generator=gen(1))
    x = policy.renoise(x_next, i, gen(2))
    assert abs(x.var().item() - (1 - a)) < 0.02


def test_ddpm_with_exact_epsilon_samples_the_mixture():
    mix = GaussianMixture([[[-2.0, 0.0]], [[2.0, 0.0]]], [0.4, 0.4], [0.7, 0.3])
    sched = make_scheduler("ddpm", clip_sample=False)
    policy = DiffusionPolicy(MixtureEpsilonNetwork(mix, sched.alphas_cumprod), sched, 100, 1, 2)
    x = policy.sample(None, 4000, gen(0))
    right = (x[:, 0, 0] > 0).float().mean().item()
    assert abs(right - 0.3) < 0.03
    assert abs(x[x[:, 0, 0] > 0][:, 0, 1].std().item() - 0.4) < 0.05


def test_denoise_then_renoise_keeps_the_marginals():
    """The inner-MCMC move (step to level i+1, re-noise back to i) leaves p_i invariant: with
    the exact epsilon, four moves per level sample the same mixture as one."""
    mix = GaussianMixture([[[-1.0, 0.0]], [[1.0, 0.0]]], [0.2, 0.2], [0.8, 0.2])
    sched = make_scheduler("ddpm", clip_sample=False)
    policy = DiffusionPolicy(MixtureEpsilonNetwork(mix, sched.alphas_cumprod), sched, 50, 1, 2)
    g = gen(0)
    x = policy.initial_noise(8000, g)
    for i in range(policy.num_steps):
        for m in range(4):
            x_next = policy.step(x, policy.denoise(x, i, None), i, g)
            x = policy.renoise(x_next, i, g) if m < 3 else x_next
    assert abs((x[:, 0, 0] > 0).float().mean().item() - 0.2) < 0.03


def test_bad_arguments_are_clear_errors():
    net = make_policy("ddim").network
    with pytest.raises(PolicyError, match="eta is a DDIM parameter"):
        DiffusionPolicy(net, make_scheduler("ddpm"), 6, T, D, eta=0.5)
    with pytest.raises(PolicyError, match="epsilon"):
        DiffusionPolicy(net, DDIMScheduler(num_train_timesteps=100, prediction_type="v_prediction"),
                        6, T, D)
    with pytest.raises(PolicyError, match="num_steps"):
        DiffusionPolicy(net, make_scheduler("ddim"), 1000, T, D)
    policy = make_policy("ddim")
    with pytest.raises(PolicyError, match=r"shape \[B, 8, 3\]"):
        policy.denoise(torch.zeros(2, T + 1, D), 0, None)
    with pytest.raises(PolicyError, match="step index"):
        policy.denoise(torch.zeros(2, T, D), 99, None)
    with pytest.raises(PolicyError, match="batch"):
        policy.sample(None, 0)
