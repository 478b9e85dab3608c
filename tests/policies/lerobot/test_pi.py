"""LeRobot PI0 and PI05 (toy sizes, built offline: helpers.pi_policy) steered in place."""

import pytest
import torch

from tests.policies.lerobot import helpers
from tests.policies.lerobot.helpers import (
    pi_policy,
    reach,
    smolvla_observation,
    tiny_vlm,
    vlr,
    vsl,
)
from vls.policies.base import DenoisingPolicy
from vls.steering import preset


@pytest.fixture(scope="module")
def tokenizer_dir(tmp_path_factory):
    return tiny_vlm(tmp_path_factory.mktemp("tokenizer"))


@pytest.fixture(scope="module")
def pi0(tokenizer_dir):
    return pi_policy("pi0", tokenizer_dir)


@pytest.fixture(scope="module")
def pi05(tokenizer_dir):
    return pi_policy("pi05", tokenizer_dir)


rollout = helpers.flow_rollout


def guidance_off_is_select_action(policy, pre, post):
    expected = rollout(policy, pre, post)  # 9 actions: 3 chunks of 4
    steering = vsl.attach(policy, reach, preset("base"), postprocessor=post)
    got = rollout(policy, pre, post)
    steering.detach()
    assert steering.chunks == 3
    assert torch.equal(got, expected)
    assert torch.equal(rollout(policy, pre, post), expected)  # detached: LeRobot's own again


def guidance_raises_the_reward(policy, pre, post):
    def mean(config):
        return helpers.mean_final_reward(policy, pre, post, config, reach, smolvla_observation,
                                         eta=0.5)

    off, on = mean(preset("base", particles=8)), mean(preset("vls", particles=8))
    assert on > off + 0.1, (off, on)


def test_pi0_guidance_off_one_particle_is_lerobots_select_action(pi0):
    guidance_off_is_select_action(*pi0)


def test_pi0_guidance_raises_the_reward(pi0):
    guidance_raises_the_reward(*pi0)


def the_view_follows_lerobots_flow_convention(policy):
    view = vlr.make_view(policy)
    assert isinstance(view, DenoisingPolicy) and view.time_convention == "flow-pi0"
    assert (view.horizon, view.action_dim, view.num_steps) == (8, 8, 5)


def test_pi0_the_view_follows_lerobots_flow_convention(pi0):
    the_view_follows_lerobots_flow_convention(pi0[0])


def test_pi05_guidance_off_one_particle_is_lerobots_select_action(pi05):
    guidance_off_is_select_action(*pi05)


def test_pi05_guidance_raises_the_reward(pi05):
    guidance_raises_the_reward(*pi05)


def test_pi05_the_view_follows_lerobots_flow_convention(pi05):
    the_view_follows_lerobots_flow_convention(pi05[0])
