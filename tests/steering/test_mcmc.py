import torch

from tests.conftest import gen, make_policy
from vls.steering.mcmc import refine_level


class Recorder:
    """A stand-in policy whose renoise records what it was given."""

    def __init__(self):
        self.seen = []

    def renoise(self, x_next, i, generator):
        self.seen.append((x_next.clone(), i))
        return x_next + 100.0


def test_cycles_update_then_renoise_steps_minus_one_times():
    rec = Recorder()
    out = refine_level(rec, torch.zeros(1), 3, 4, lambda x: x + 1.0, None)
    assert [float(v) for v, _ in rec.seen] == [1.0, 102.0, 203.0]
    assert all(i == 3 for _, i in rec.seen)
    assert float(out) == 303.0
    assert float(refine_level(rec, torch.zeros(1), 3, 1, lambda x: x + 1.0, None)) == 0.0


def test_refined_sample_stays_at_its_level():
    """A real policy: after refinement x is still a level-i sample (unit variance at level 0)."""
    policy = make_policy("ddpm")
    x = policy.initial_noise(4000, gen(0))
    g = gen(1)
    y = refine_level(policy, x, 0, 4,
                     lambda v: policy.step(v, policy.denoise(v, 0, None), 0, g), g)
    assert not torch.equal(x, y)
    assert abs(y.var().item() - 1.0) < 0.05
