"""Every step count samples from the top noise level (issue 23).

On an exact three-mode mixture (weights 0.55 / 0.30 / 0.15) the unsteered samplers must return
the mode masses at step counts that do and do not divide the 100 training steps. diffusers'
default "leading" spacing started 60 steps at t = 59 (masses 0.31 / 0.53 / 0.16) and 70 or 75
steps at t = 69 / 74. Tolerance 0.03 per mode: 6000 samples (binomial sd <= 0.0065) plus the
samplers' discretisation error, measured at most 0.015 at these counts (about 0.03 at 20 steps
and 0.05 at 10, where the modes' separation of 6 sd is hard for any few-step sampler: that error
is not the spacing's, so fewer steps are checked only for where they start).
"""

import pytest
import torch

from vls.policies import DiffusionPolicy, FlowMatchingPolicy, make_scheduler
from vls.policies.analytic import GaussianMixture, MixtureEpsilonNetwork, MixtureVelocityNetwork
from vls.policies.base import PolicyError

MEANS = [[[-3.0, 0.0]], [[0.0, 0.0]], [[3.0, 0.0]]]
WEIGHTS = [0.55, 0.30, 0.15]
MIX = GaussianMixture(MEANS, [0.5, 0.5, 0.5], WEIGHTS)
CENTRES = torch.tensor(MEANS, dtype=torch.float64)[:, 0]
TOL = 0.03


def mode_masses(policy, n=6000):
    x = policy.sample(None, n, torch.Generator().manual_seed(0))[:, 0].double()  # [n, 2]
    nearest = torch.cdist(x, CENTRES).argmin(dim=1)
    return [float((nearest == m).double().mean()) for m in range(len(WEIGHTS))]


def diffusion(kind, steps, eta=0.0, **kw):
    sched = make_scheduler(kind, clip_sample=False, **kw)
    return DiffusionPolicy(MixtureEpsilonNetwork(MIX, sched.alphas_cumprod), sched, steps, 1, 2,
                           eta=eta)


CASES = [("ddpm", 50, 0.0), ("ddpm", 60, 0.0), ("ddpm", 75, 0.0),
         ("ddim", 40, 0.0), ("ddim", 60, 0.0), ("ddim", 70, 0.0),
         ("ddim", 50, 1.0), ("ddim", 60, 1.0), ("ddim", 70, 1.0),
         ("flow", 50, 0.0), ("flow", 60, 0.0), ("flow", 70, 1.0)]


@pytest.mark.slow
@pytest.mark.parametrize("kind, steps, eta", CASES, ids=[f"{k}-{n}-eta{e:g}" for k, n, e in CASES])
def test_unsteered_samplers_draw_the_exact_mode_masses(kind, steps, eta):
    if kind == "flow":
        policy = FlowMatchingPolicy(MixtureVelocityNetwork(MIX), steps, 1, 2, eta=eta)
    else:
        policy = diffusion(kind, steps, eta)
    got = mode_masses(policy)
    assert all(abs(g - w) < TOL for g, w in zip(got, WEIGHTS, strict=True)), got


@pytest.mark.parametrize("kind", ["ddpm", "ddim"])
def test_every_step_count_starts_at_the_top_and_ends_clean(kind):
    for steps in range(1, 101):
        policy = diffusion(kind, steps)
        assert policy.timestep(0) == 99, steps
        assert policy._prev == [*policy._timesteps[1:], -1]
        assert policy._abar_next[-1] == 1.0  # the last step lands on the clean sample


def test_a_spacing_that_starts_below_the_top_is_refused():
    with pytest.raises(PolicyError, match=r"'leading' timestep spacing at 60 steps starts at "
                                          r"t = 59, below the top noise level t = 99"):
        diffusion("ddim", 60, timestep_spacing="leading")
    # leading at 100 of 100 steps does start at the top
    assert diffusion("ddpm", 100, timestep_spacing="leading").timestep(0) == 99


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_the_ddim_step_for_uneven_spacing_is_diffusers_update(eta):
    """Where the spacing is uniform both paths apply: vls's DDIM update equals diffusers'."""
    policy = diffusion("ddim", 10, eta)
    assert policy._diffusers_ddim  # trailing at a divisor of T is uniform
    x = torch.randn(5, 1, 2, generator=torch.Generator().manual_seed(3))
    for i in range(policy.num_steps):
        eps = policy.denoise(x, i, None)
        ours = policy._ddim_step(x, eps, i, torch.Generator().manual_seed(i))
        theirs = policy.step(x, eps, i, torch.Generator().manual_seed(i))
        torch.testing.assert_close(ours, theirs, rtol=1e-6, atol=1e-6)
        x = theirs
    assert not diffusion("ddim", 60)._diffusers_ddim  # uneven: vls's update runs


def test_checkpoints_sample_with_the_spacing_they_record():
    from vls.training.checkpoint import build_network, build_policy
    from vls.training.config import TrainConfig

    cfg = TrainConfig(obs_dim=3, action_dim=2, num_steps=8, channels=(8, 16), emb_dim=8)
    assert cfg.timestep_spacing == "trailing"
    assert build_policy(cfg, build_network(cfg)).timestep(0) == 99
    lerobot_like = cfg.replace(timestep_spacing="leading")  # as vls eval records a LeRobot one
    assert build_policy(lerobot_like, build_network(lerobot_like)).timestep(0) == 84
