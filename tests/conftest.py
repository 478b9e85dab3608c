"""Shared fixtures: tiny policies of every sampler kind and a path-to-point reward."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

import vls.envs  # noqa: F401  -- chooses MuJoCo's GL backend before anything imports mujoco
from vls.policies import DiffusionPolicy, FlowMatchingPolicy, make_scheduler
from vls.policies.networks import TemporalConvDenoiser

T, D = 8, 3


def pytest_collection_modifyitems(config, items):
    """Skip `gpu` tests without CUDA and `weights` tests without VLS_WEIGHTS_DIR on disk."""
    weights = os.environ.get("VLS_WEIGHTS_DIR")
    for item in items:
        if "gpu" in item.keywords and not torch.cuda.is_available():
            item.add_marker(pytest.mark.skip(reason="needs a CUDA device"))
        if "weights" in item.keywords and not (weights and Path(weights).is_dir()):
            item.add_marker(pytest.mark.skip(reason="needs pretrained weights in VLS_WEIGHTS_DIR"))
SAMPLERS = ["ddpm", "ddim", "ddim-eta", "flow", "flow-eta"]


def make_policy(kind: str, cond_dim: int = 0, steps: int = 6, seed: int = 0):
    """A randomly initialised tiny conv denoiser under the named sampler."""
    torch.manual_seed(seed)
    flow = kind.startswith("flow")
    net = TemporalConvDenoiser(D, cond_dim=cond_dim, channels=(16, 32), emb_dim=16,
                               time_scale=1000.0 if flow else 1.0).eval()
    eta = 0.5 if kind.endswith("-eta") else 0.0
    if flow:
        return FlowMatchingPolicy(net, steps, T, D, eta=eta)
    return DiffusionPolicy(net, make_scheduler(kind.split("-")[0]), steps, T, D, eta=eta)


@pytest.fixture(params=SAMPLERS)
def policy(request):
    return make_policy(request.param)


def reach_reward(target=(0.3, -0.2, 0.1), step=0.1, scale=0.2):
    """R in (0, 1]: exp(-||end of the decoded path - target|| / scale), path = cumsum(step * a)."""
    target = torch.tensor(target)

    def reward(chunk: torch.Tensor) -> torch.Tensor:  # [B, T, D] -> [B]
        end = (step * chunk).sum(dim=1)
        return torch.exp(-(end - target).norm(dim=-1) / scale)

    return reward


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)
