import pytest
import torch

from vls.policies.base import PolicyError, broadcast_condition
from vls.policies.networks import TemporalConvDenoiser, sinusoidal_embedding


def test_shapes_and_conditioning():
    net = TemporalConvDenoiser(7, cond_dim=5, channels=(16, 32), emb_dim=16)
    cond = net.encode(torch.randn(5))
    assert cond.shape == (1, 5)
    out = net(torch.randn(4, 16, 7), torch.full((4,), 3.0), cond.expand(4, 5))
    assert out.shape == (4, 16, 7)
    with pytest.raises(ValueError, match="conditional"):
        net(torch.randn(4, 16, 7), torch.zeros(4), None)
    with pytest.raises(ValueError, match="5 features"):
        net.encode(torch.randn(6))


def test_output_depends_on_time_and_condition():
    torch.manual_seed(0)
    net = TemporalConvDenoiser(3, cond_dim=2, channels=(16, 32), emb_dim=16)
    x = torch.randn(1, 8, 3)
    a = net(x, torch.tensor([1.0]), torch.tensor([[0.0, 0.0]]))
    assert not torch.allclose(a, net(x, torch.tensor([50.0]), torch.tensor([[0.0, 0.0]])))
    assert not torch.allclose(a, net(x, torch.tensor([1.0]), torch.tensor([[1.0, -1.0]])))


def test_condition_is_shared_as_a_view_not_copied():
    cond = torch.randn(1, 5)
    shared = broadcast_condition(cond, 16)
    assert shared.shape == (16, 5) and shared.stride(0) == 0
    assert shared.data_ptr() == cond.data_ptr()
    with pytest.raises(PolicyError, match="does not match"):
        broadcast_condition(torch.randn(3, 5), 16)


def test_sinusoidal_embedding_golden():
    e = sinusoidal_embedding(torch.tensor([0.0, 1.0]), 4)
    # freqs = [1, 1/100]; [sin(t f), cos(t f)]
    expected = torch.tensor([[0.0, 0.0, 1.0, 1.0],
                             [0.8414710, 0.0099998, 0.5403023, 0.99995]])
    assert torch.allclose(e, expected, atol=1e-5)


def test_policies_implement_the_protocol():
    from tests.conftest import SAMPLERS, make_policy
    from vls.policies import DenoisingPolicy

    for kind in SAMPLERS:
        policy = make_policy(kind)
        assert isinstance(policy, DenoisingPolicy)
        assert policy.time_convention == ("flow-pi0" if kind.startswith("flow")
                                          else "diffusion-epsilon")
