import pytest
import torch

from tests.conftest import D, T, gen, make_policy
from vls.policies import FlowMatchingPolicy, PolicyError
from vls.policies.analytic import GaussianMixture, MixtureVelocityNetwork


def lerobot_style_loop(policy, batch, seed):
    """pi0's sample_actions: dt = -1/N, x_t += dt * v_t from t = 1 down to 0."""
    g = gen(seed)
    x = torch.randn((batch, T, D), generator=g)
    dt = -1.0 / policy.num_steps
    t = 1.0
    with torch.no_grad():
        for _ in range(policy.num_steps):
            x = x + dt * policy.network(x, torch.full((batch,), t), None)
            t += dt
    return x


def test_unsteered_flow_is_the_pi0_euler_loop():
    policy = make_policy("flow")
    assert torch.allclose(policy.sample(None, 3, gen(5)), lerobot_style_loop(policy, 3, 5),
                          atol=1e-6)
    assert not policy.stochastic and make_policy("flow-eta").stochastic


def test_time_grid_and_predicted_action():
    policy = make_policy("flow")
    assert [policy.t(i) for i in range(7)] == pytest.approx([1 - i / 6 for i in range(7)])
    x, v = torch.randn(2, T, D), torch.randn(2, T, D)
    assert torch.allclose(policy.predict_x0(x, v, 2), x - (1 - 2 / 6) * v)  # x0 = x - t v
    assert torch.allclose(policy.guide(x, v, torch.ones_like(v), 0.5, 2), v - 0.5)


def test_guided_velocity_step_ascends():
    policy = make_policy("flow")
    x, v, g = torch.randn(1, T, D), torch.randn(1, T, D), torch.randn(1, T, D)
    moved = policy.step(x, policy.guide(x, v, g, 1.0, 0), 0, None) - policy.step(x, v, 0, None)
    assert (moved * g).sum() > 0


def test_stochastic_step_at_eta_zero_is_euler():
    base = make_policy("flow")
    policy = FlowMatchingPolicy(base.network, 6, T, D, eta=0.0)
    x, v = torch.randn(2, T, D), torch.randn(2, T, D)
    assert torch.equal(policy.step(x, v, 1, None), x + (policy.t(2) - policy.t(1)) * v)


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_exact_velocity_samples_the_mixture(eta):
    """With the exact velocity both the ODE and the eta = 1 SDE keep the data's marginals."""
    mix = GaussianMixture([[[-2.0, 0.0]], [[2.0, 0.0]]], [0.4, 0.4], [0.7, 0.3])
    policy = FlowMatchingPolicy(MixtureVelocityNetwork(mix), 100, 1, 2, eta=eta)
    x = policy.sample(None, 4000, gen(0))
    right = (x[:, 0, 0] > 0).float().mean().item()
    assert abs(right - 0.3) < 0.03
    assert abs(x[x[:, 0, 0] > 0][:, 0, 1].std().item() - 0.4) < 0.06


def test_renoise_is_the_forward_transition():
    """Action 0: x_t' ~ N(0, t'^2); renoised back to t: N(0, t^2)."""
    policy = make_policy("flow")
    i = 3
    t, t_next = policy.t(i), policy.t(i + 1)
    x = policy.renoise(t_next * torch.randn(20000, T, D, generator=gen(1)), i, gen(2))
    assert abs(x.var().item() - t**2) < 0.02


def test_bad_arguments():
    net = make_policy("flow").network
    with pytest.raises(PolicyError):
        FlowMatchingPolicy(net, 0, T, D)
    with pytest.raises(PolicyError):
        FlowMatchingPolicy(net, 5, T, D, eta=1.5)


def test_stochastic_step_injects_the_stated_noise():
    """eta = 1: the injected noise has the posterior's sd sigma = t' sqrt(1 - r^2)."""
    policy = FlowMatchingPolicy(make_policy("flow").network, 6, T, D, eta=1.0)
    i = 2
    t, t_next = policy.t(i), policy.t(i + 1)
    r = ((1 - t) * t_next) / ((1 - t_next) * t)
    sigma = t_next * (1 - r**2) ** 0.5
    x, v = torch.randn(1, T, D).expand(20000, T, D), torch.randn(1, T, D).expand(20000, T, D)
    y = policy.step(x, v, i, gen(0))
    assert abs(y.std(dim=0).mean().item() - sigma) < 0.01
    # the mean is the deterministic part: alpha' x0_hat + sqrt(t'^2 - sigma^2) eps_hat
    x0, eps = x[0] - t * v[0], x[0] + (1 - t) * v[0]
    mean = (1 - t_next) * x0 + (t_next**2 - sigma**2) ** 0.5 * eps
    assert torch.allclose(y.mean(dim=0), mean, atol=0.03)
