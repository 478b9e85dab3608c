"""The ITPS baseline (Wang et al., 2024, "Inference-Time Policy Steering through Human
Interactions"; reference: github.com/yanweiw/itps, `DiffusionModel.conditional_sample` and
`guide_gradient` in `itps/common/policies/diffusion/modeling_diffusion.py`), as its authors run it.

ITPS steers a frozen diffusion policy with what a user gives: a point or a sketch of the path.
The sketch is resampled to the chunk's T steps (`linspace` indices), the cost is the mean over t
of the L2 distance between the chunk's positions and the sketch's, and its raw gradient at the
*noisy* sample is added to the predicted noise, eps_hat = eps + ratio * grad(cost), ratio 60 for
stochastic sampling (SS: M = 4 passes per level, each pass but the last re-noising the predicted
clean sample back to the level, `add_noise(clean, z, t)`) and 20 for plain guided diffusion.

Here, as a user would steer a tabletop task:
- the input is the target point, the object named in the instruction (the first keypoint the
  offline compiler's program refers to, tracked), and the user lets go once the hand is within
  `RELEASE_M` of it: from then on the frozen policy runs unguided (its grasp, pull or press).
- Maze2D's actions are positions; here they are end-effector deltas, so the chunk's positions are
  the hand's path p_t = p_0 + sum_{s<=t} gain step_m a_s (the suite's decoding, unclipped), and
  distances are measured in units of one action step (gain * step_m), the analogue of Maze2D's
  normalised positions. With positions as actions the cost's gradient is 1/T per element; with
  deltas the first action moves every later point, so it is up to T times larger, and the ratio
  is divided by the horizon (60 / 16 = 3.75). Measured on the play policy (8 samples, a target
  8 cm away on each axis, mean path cost in steps): ratio 0: 12.4, 2: 8.6, 5: 5.8, 10: 7.1,
  60: 12.9 (saturated at the clip and overshooting).
- `itps`: ITPS's own setting, one sample, SS. `itps-b10`: 10 samples in a batch, the one with the
  lowest cost executed (ITPS's post-hoc ranking on top of SS): more than ITPS uses, labelled.
Diffusion policies only (ITPS's form needs abar_k).
"""

from __future__ import annotations

import math
import re
from typing import Any

import torch
from torch import Tensor

from vls.evaluation.dynaguide import GuidedRunner

RATIO_SS, PASSES, RELEASE_M = 60.0, 4, 0.04


def user_target(program: Any) -> int:
    """The keypoint a user would point at: the first one the compiled program refers to."""
    ids = [int(i) for s in program.stages for i in re.findall(r"kp\[(\d+)\]", s.source)]
    return ids[0] if ids else 0


def path_cost(space: Any, hand: Tensor, guide: Tensor):
    """cost(chunk [B, T, A] normalised) -> [B]: mean_t ||p_t - guide_t|| / (gain step_m);
    `guide` `[G, 3]` metres, resampled to T as ITPS does."""
    unit = space.gain * space.step_m

    def cost(chunk: Tensor) -> Tensor:
        t = chunk.shape[1]
        g = guide[torch.linspace(0, guide.shape[0] - 1, t).long()]  # [T, 3]
        a = space.normalizer.unnormalize(chunk)[..., :3]
        path = hand + torch.cumsum(unit * a, dim=1)  # [B, T, 3]
        return torch.linalg.vector_norm(path - g, dim=-1).mean(dim=1) / unit

    return cost


def itps_sample(policy: Any, condition: Tensor, cost: Any, batch: int, ratio: float,
                passes: int, generator: torch.Generator | None) -> Tensor:
    """ITPS's `conditional_sample` with SS over the policy's levels -> `[B, T, A]`."""
    if not hasattr(policy, "abar") or not policy.time_convention.startswith("diffusion"):
        raise ValueError("itps needs a diffusion (epsilon) policy")
    x = policy.initial_noise(batch, generator)
    for i in range(policy.num_steps):
        a = policy.abar(i)
        for m in range(passes):
            with torch.no_grad():
                out = policy.denoise(x, i, condition)
            if ratio > 0:
                with torch.enable_grad():
                    xl = x.detach().requires_grad_(True)
                    (g,) = torch.autograd.grad(cost(xl).sum(), xl)
                out = out + ratio * g
            if m < passes - 1:
                clean = policy.predict_x0(x, out, i)
                z = torch.randn(x.shape, generator=generator, dtype=x.dtype)
                x = math.sqrt(a) * clean + math.sqrt(1.0 - a) * z
            else:
                with torch.no_grad():
                    x = policy.step(x, out, i, generator)
    return x


def itps_runner(ckpt: Any, space: Any, source: Any, target: int, seed: int, batch: int = 1,
                tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> GuidedRunner:
    offset = torch.tensor(tcp_offset, dtype=torch.float32)
    released = {"done": False}

    def sample(runner: GuidedRunner, condition: Tensor):
        hand = torch.tensor(runner.state[:3], dtype=torch.float32) + offset
        goal = source.positions()[target]
        dist = float(torch.linalg.vector_norm(goal - hand))
        if runner.trace == []:
            released["done"] = False
        released["done"] = released["done"] or dist < RELEASE_M
        if released["done"]:  # the user has let go: the frozen policy's own sampler
            return runner.policy.sample(condition, 1, runner.generator)[0], {
                "guided": False, "distance_m": dist}
        cost = path_cost(space, hand, goal[None])
        ratio = RATIO_SS / runner.cfg.horizon  # per-element scale of delta actions (above)
        x = itps_sample(runner.policy, condition, cost, batch, ratio, PASSES,
                        runner.generator)
        with torch.no_grad():
            c = cost(x)
        k = int(torch.argmin(c))
        return x[k], {"guided": True, "distance_m": dist, "cost": float(c[k]),
                      "particles": batch}

    return GuidedRunner(ckpt, seed, sample)
