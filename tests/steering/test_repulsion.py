import torch

from tests.conftest import gen, make_policy, reach_reward
from vls.policies.analytic import GaussianMixture, MixtureVelocityNetwork
from vls.policies.flow import FlowMatchingPolicy
from vls.steering import preset, steer
from vls.steering.repulsion import mean_pairwise_distance, pairwise_rms_distance, repulsion_gradient


def potential(x, eps):
    d = pairwise_rms_distance(x)
    off = ~torch.eye(x.shape[0], dtype=torch.bool)
    return (1.0 / (d[off] + eps)).sum()


def test_gradient_is_minus_grad_of_the_potential_at_unit_rms():
    x = torch.randn(5, 4, 3, generator=gen(0), dtype=torch.float64)
    xl = x.clone().requires_grad_(True)
    (du,) = torch.autograd.grad(potential(xl, 0.01), xl)
    want = -du
    want = want / want.pow(2).flatten(1).mean(1).sqrt()[:, None, None]
    assert torch.allclose(repulsion_gradient(x, 0.01), want, atol=1e-10)


def test_pushes_apart_and_ignores_identical_copies():
    x = torch.tensor([[[0.0]], [[1.0]]])
    g = repulsion_gradient(x, 0.01)
    assert g[0, 0, 0] < 0 < g[1, 0, 0]
    same = torch.zeros(3, 2, 2)
    assert torch.equal(repulsion_gradient(same, 0.01), torch.zeros_like(same))
    assert torch.equal(repulsion_gradient(torch.ones(1, 2, 2), 0.01), torch.zeros(1, 2, 2))


def spreads(policy, reward, scale, seeds=(0, 1, 2)):
    off = preset("base", particles=16)
    on = off.replace(repulsion_scale=scale, repulsion_window=(0.0, 0.5))
    return [(mean_pairwise_distance(steer(policy, None, reward, off, gen(s)).particles),
             mean_pairwise_distance(steer(policy, None, reward, on, gen(s)).particles))
            for s in seeds]


def test_repulsion_widens_a_narrow_policy():
    """Exact single narrow mode: the early push survives the contraction to the mode."""
    mix = GaussianMixture([[[0.0, 0.0]]], [0.05], [1.0])
    policy = FlowMatchingPolicy(MixtureVelocityNetwork(mix), 10, 1, 2)
    for off, on in spreads(policy, reach_reward(target=(0.0, 0.0), step=1.0), 1.0):
        assert on > 1.3 * off  # measured 1.6-1.8x


def test_repulsion_widens_every_sampler(policy):
    for off, on in spreads(policy, reach_reward(), 1.0):
        assert on > off  # measured 1.05x (DDPM, noise-dominated) to 1.5x


def test_repulsion_is_only_applied_in_its_window():
    policy = make_policy("ddim")
    cfg = preset("base", particles=4, repulsion_scale=0.5, repulsion_window=(0.0, 0.5))
    res = steer(policy, None, reach_reward(), cfg, gen(0))
    assert res.trace_dict()["repelled"] == [True] * 3 + [False] * 3
