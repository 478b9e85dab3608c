import math

import pytest
import torch

from tests.conftest import gen
from vls.steering.fk import (
    FKState,
    effective_sample_size,
    normalized_weights,
    resample_indices,
    systematic_indices,
)


def test_weights_and_ess_golden():
    log_w = torch.log(torch.tensor([1.0, 2.0, 3.0]))
    assert torch.allclose(normalized_weights(log_w), torch.tensor([1 / 6, 2 / 6, 3 / 6]).double())
    assert effective_sample_size(log_w) == pytest.approx(36 / 14)  # 1 / sum w^2
    assert effective_sample_size(torch.zeros(8)) == pytest.approx(8.0)
    # large potentials must not overflow
    assert effective_sample_size(torch.tensor([1000.0, 1000.0, -1000.0])) == pytest.approx(2.0)


def test_systematic_indices_golden():
    w = torch.tensor([0.1, 0.2, 0.3, 0.4])
    # points (0.5 + j) / 4 = 0.125, 0.375, 0.625, 0.875; cdf 0.1, 0.3, 0.6, 1.0
    assert systematic_indices(w, 0.5).tolist() == [1, 2, 3, 3]
    assert systematic_indices(w, 0.0).tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("method", ["multinomial", "systematic"])
def test_resampling_frequencies_follow_the_weights(method):
    log_w = torch.log(torch.tensor([0.1, 0.2, 0.3, 0.4]))
    g = gen(0)
    counts = torch.zeros(4)
    for _ in range(2000):
        counts += torch.bincount(resample_indices(log_w, method, g), minlength=4)
    assert torch.allclose(counts / counts.sum(), torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.01)


def test_potentials_golden():
    r1, r2 = torch.tensor([0.2, 0.8]), torch.tensor([0.6, 0.4])
    expected = {  # log w after two levels, lambda = 2
        "current": 2 * (r1 + r2),
        "max": 2 * (r1 + torch.maximum(r1, r2)),
        "sum": 2 * (r1 + (r1 + r2)),
        "diff": 2 * r2,  # telescopes to the last reward
    }
    for potential, want in expected.items():
        s = FKState.start(2)
        s.update(r1, potential, 2.0)
        s.update(r2, potential, 2.0)
        assert torch.allclose(s.log_w, want.double()), potential


def test_reindex_copies_history_and_resets_weights():
    s = FKState.start(3)
    s.update(torch.tensor([0.1, 0.5, 0.9]), "diff", 1.0)
    s.reindex(torch.tensor([2, 2, 0]))
    assert torch.equal(s.log_w, torch.zeros(3, dtype=torch.float64))
    s.update(torch.tensor([1.0, 1.0, 1.0]), "diff", 1.0)
    assert torch.allclose(s.log_w, torch.tensor([0.1, 0.1, 0.9]).double())
    assert math.isclose(float(s.best[2]), 1.0)
