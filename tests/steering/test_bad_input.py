"""Bad input gives a clear error or a documented guard, never a silent NaN chunk."""

import pytest
import torch

from tests.conftest import gen, make_policy, reach_reward
from vls.policies import PolicyError
from vls.steering import ConfigError, RewardError, SteeringError, preset, steer
from vls.steering.guidance import evaluate, safe_gradient

CFG = preset("vls", particles=4)


def nan_for_particle(k):
    good = reach_reward()

    def reward(chunk):
        r = good(chunk)
        return torch.where(torch.arange(len(r)) == k, torch.full_like(r, float("nan")), r)

    return reward


def test_nan_reward_raises_with_step_and_particle():
    with pytest.raises(RewardError, match=r"NaN/Inf for particle\(s\) \[2\] at step 0"):
        steer(make_policy("ddpm"), None, nan_for_particle(2), CFG, gen(0))


def test_nan_reward_penalized_is_finite_and_never_chosen():
    cfg = CFG.replace(nonfinite="penalize", fk=False)
    res = steer(make_policy("ddpm"), None, nan_for_particle(2), cfg, gen(0))
    assert torch.isfinite(res.particles).all() and torch.isfinite(res.rewards).all()
    assert res.rewards[2] == 0 and res.index != 2


def test_inf_reward_raises():
    with pytest.raises(RewardError, match="NaN/Inf"):
        steer(make_policy("flow"), None, lambda c: c.sum((1, 2)) * float("inf"),
              CFG.replace(fk=False), gen(0))


@pytest.mark.parametrize("bad, match", [
    (lambda c: reach_reward()(c)[:, None], r"shape \[4\]"),
    (lambda c: reach_reward()(c)[:2], r"shape \[4\]"),
    (lambda c: 0.5, "must return a tensor"),
    (lambda c: (c > 0).sum((1, 2)), "floating-point"),
    (lambda c: torch.ones(c.shape[0]), "not differentiable"),
    (lambda c: 1 / 0, "reward raised ZeroDivisionError at step 0"),
])
def test_malformed_rewards_are_clear_errors(bad, match):
    with pytest.raises(RewardError, match=match):
        steer(make_policy("ddpm"), None, bad, CFG, gen(0))


def test_nonfinite_gradients_are_zeroed_and_counted():
    g = torch.ones(3, 2, 2)
    g[1, 0, 0] = float("nan")
    safe, _, bad = safe_gradient(g, "unit", 1.0)
    assert bad == 1 and torch.equal(safe[1], torch.zeros(2, 2)) and torch.allclose(safe[0], g[0])

    def sqrt_at_zero(chunk):  # finite value, NaN gradient for particle 0 at x = 0
        x = torch.where(torch.arange(chunk.shape[0])[:, None, None] == 0, 0 * chunk, chunk)
        return torch.sigmoid(x.abs().sqrt().sum((1, 2)) - x.abs().sqrt().sum((1, 2)).detach())

    res = steer(make_policy("ddpm"), None, sqrt_at_zero, CFG.replace(fk=False), gen(0))
    assert torch.isfinite(res.particles).all()
    assert all(b == 1 for b in res.trace_dict()["bad_grads"])


def test_gradient_clip_and_unit_scaling():
    g = torch.full((2, 2, 2), 3.0)
    g[1] = 0.5
    clipped, rms, _ = safe_gradient(g, "clip", 1.0)
    assert torch.allclose(clipped[0], torch.ones(2, 2)) and torch.allclose(clipped[1], g[1])
    assert rms == pytest.approx(1.75)
    unit, _, _ = safe_gradient(g, "unit", 1.0)
    assert torch.allclose(unit, torch.ones(2, 2, 2))
    zero, _, _ = safe_gradient(torch.zeros(1, 2, 2), "unit", 1.0)
    assert torch.equal(zero, torch.zeros(1, 2, 2))


def test_unit_dim_scales_each_action_dimension_on_its_own():
    # a gripper gradient 100x smaller than the position's keeps its share under "unit-dim"
    g = torch.zeros(1, 4, 3)
    g[0, :, 0] = torch.tensor([3.0, -3.0, 3.0, -3.0])  # position: RMS 3
    g[0, :, 2] = 0.03  # gripper: RMS 0.03; dimension 1 (rotation) untouched by the reward
    whole, _, _ = safe_gradient(g, "unit", 1.0)
    per_dim, _, _ = safe_gradient(g, "unit-dim", 1.0)
    assert whole[0, :, 2].abs().max() < 0.02
    assert torch.allclose(per_dim[0, :, 0], torch.tensor([1.0, -1.0, 1.0, -1.0]))
    assert torch.allclose(per_dim[0, :, 2], torch.ones(4))
    assert torch.equal(per_dim[0, :, 1], torch.zeros(4))  # zero stays zero


def test_grip_gain_scales_only_the_gripper_channel_of_the_guidance():
    policy = make_policy("ddim")
    x = torch.randn(3, 8, policy.action_dim, generator=gen(1))

    def reward(chunk):  # reads the path and the gripper (the last dimension)
        return torch.sigmoid(chunk[..., 0].mean(1) + chunk[..., -1].mean(1))

    cfg = CFG.replace(grad_norm="unit-dim")
    one = evaluate(policy, x, 2, None, reward, cfg, want_grad=True).grad
    three = evaluate(policy, x, 2, None, reward, cfg.replace(grip_gain=3.0), want_grad=True).grad
    assert torch.allclose(three[..., -1], 3.0 * one[..., -1]) and (one[..., -1] != 0).all()
    assert torch.allclose(three[..., :-1], one[..., :-1])
    with pytest.raises(ConfigError, match="grip_gain"):
        CFG.replace(grip_gain=-1.0)


def test_non_finite_denoiser_output_raises():
    policy = make_policy("ddim")
    policy.network.out.bias.data[0] = float("nan")
    with pytest.raises(SteeringError, match="denoiser returned NaN/Inf at step 0"):
        steer(policy, None, reach_reward(), CFG.replace(fk=False), gen(0))


def test_bad_shapes_and_counts():
    with pytest.raises(ConfigError, match="particles"):
        preset("vls", particles=0)
    policy = make_policy("ddim", cond_dim=4)
    with pytest.raises(PolicyError, match="condition batch 3"):
        steer(policy, torch.zeros(3, 4), reach_reward(), CFG.replace(fk=False), gen(0))
    with pytest.raises(ValueError, match="4 features"):
        policy.encode(torch.zeros(5))
    with pytest.raises(SteeringError, match="DenoisingPolicy"):
        steer(policy.network, None, reach_reward(), CFG, gen(0))
    with pytest.raises(SteeringError, match="SteeringConfig"):
        steer(policy, None, reach_reward(), {"particles": 4}, gen(0))
