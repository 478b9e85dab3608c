"""The methods an evaluation compares, all on the same frozen policy and seeds.

  base             the frozen policy, unsteered (its own sampler)
  no-prior         the `vls` controller and rewards on an unlearned prior: the exact denoiser of
                   N(0, I) over normalised chunks, through the same sampler. A steering gain
                   counts only where `vls` beats both `base` and this (DESIGN.md).
  itps             ITPS as its authors run it (itps.py): the user's target point (the object the
                   instruction names), guidance eps + 60 grad(mean_t ||p_t - target||) at the
                   noisy sample, stochastic sampling (4 passes per level), one sample; released
                   once the hand is within 4 cm (the frozen policy then runs unguided)
  itps-b10         the same with 10 samples per chunk, the lowest-cost one executed (more than
                   ITPS uses: labelled)
  itps-target      the earlier ITPS-style row: the path's end guided to the target keypoint for
                   the whole episode, unit-RMS gradients at lambda 10, MCMC, best of 10
  dynaguide        DynaGuide as its authors run it (dynaguide.py): a dynamics model learned on the
                   play data predicts the embedding of the demonstration's last observation from
                   (observation, chunk); guidance = scale x the raw gradient at the noisy action of
                   logsumexp(-||goal_j - prediction|| / alpha) over the task's goal embeddings
                   (last steps of held-out demonstrations); one sample, 4 stochastic-sampling
                   passes per level, no stages / FK / repulsion / adaptive strength (tabletop;
                   features: simulator scene state in place of DINOv2)
  vls              the paper's method: stage programs, gradient guidance, RBF repulsion, inner
                   MCMC, FK resampling, adaptive strength, Schmitt-trigger stage switching
  vls-no-grad / vls-no-fk / vls-no-rbf   one steering term removed
  vls-no-adaptive  lambda fixed at lambda_max / 2 (the adaptive schedule's first-chunk value)
  vls-no-schmitt   the trigger without its hysteresis band (one threshold, same retry rules)
  vls-sample       the executed chunk drawn by the final FK weights (the paper's selection)
                   instead of the highest final reward (vls's `selection = best`)
  vls-pN           `vls` with N particles (the particle-count sweep)
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import torch

from vls.control import ControllerConfig
from vls.policies.analytic import GaussianMixture, MixtureEpsilonNetwork, MixtureVelocityNetwork
from vls.policies.diffusion import make_scheduler
from vls.steering import SteeringConfig, preset
from vls.training.checkpoint import Checkpoint, build_policy

BASE_METHODS = ("base", "no-prior", "itps", "itps-b10", "itps-target", "dynaguide", "vls",
                "vls-no-grad", "vls-no-fk", "vls-no-rbf", "vls-no-adaptive", "vls-no-schmitt",
                "vls-sample")
ABLATIONS = ("vls-no-grad", "vls-no-fk", "vls-no-rbf", "vls-no-adaptive", "vls-no-schmitt",
             "vls-sample")


class MethodError(ValueError):
    pass


@dataclass(frozen=True)
class Method:
    name: str
    steered: bool = True
    steering: SteeringConfig = field(default_factory=lambda: preset("vls"))
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    program: str = "stages"  # "stages" | "itps" | "target" (itps-target) | "dynaguide"
    particles: int = 1  # samples per chunk of a baseline's own runner (itps)
    prior: bool = False  # steer N(0, I) instead of the policy (no-prior)


def for_suite(method: Method, suite_name: str) -> Method:
    """The method with its controller's gripper events set for the suite's robot (its finger
    joints, how near the hand a held object's keypoint is) and the suite's guidance ceiling and
    gradient normalisation (`Suite.lambda_max`, `Suite.grad_norm`, and `base_floor`, `patience`,
    `min_progress`, `grip_gain`, `reward_steps`: every gradient-steered method of the suite
    gets the same); other suites keep the defaults."""
    from dataclasses import replace

    from vls.envs.suites import get_suite

    suite = get_suite(suite_name)
    fields = ("finger_gap", "grasp_distance", "grasp_settle", "drop_distance", "hold_gap",
              "lambda_max", "move_gain", "reward_steps", "base_floor", "patience",
              "min_progress")
    changes = {k: getattr(suite, k) for k in fields if getattr(suite, k) is not None}
    if changes:
        method = replace(method, controller=replace(method.controller, **changes))
    steer = {k: getattr(suite, k) for k in ("grad_norm", "grip_gain")
             if getattr(suite, k) is not None}
    if steer and method.steering is not None:
        method = replace(method, steering=method.steering.replace(**steer))
    return method


def get_method(name: str) -> Method:
    m = re.fullmatch(r"vls-p(\d+)", name)
    if m:
        n = int(m.group(1))
        if not 1 <= n <= 256:
            raise MethodError(f"{name}: particle count must be in 1..256")
        # one particle cannot be repelled or resampled: the sweep's p1 is guidance + MCMC alone
        return Method(name, steering=preset("vls", particles=n, fk=n > 1,
                                            repulsion_scale=0.5 if n > 1 else 0.0))
    table = {
        "base": Method("base", steered=False),
        "no-prior": Method("no-prior", prior=True),
        "itps": Method("itps", program="itps"),
        "itps-b10": Method("itps-b10", program="itps", particles=10),
        "itps-target": Method("itps-target", steering=preset("vls", fk=False,
                                                             repulsion_scale=0.0),
                              controller=ControllerConfig(adaptive=False), program="target"),
        "dynaguide": Method("dynaguide", steering=preset("vls", fk=False, repulsion_scale=0.0,
                                                         mcmc_steps=1),
                            controller=ControllerConfig(adaptive=False), program="dynaguide"),
        "vls": Method("vls"),
        "vls-no-grad": Method("vls-no-grad", steering=preset("no-grad")),
        "vls-no-fk": Method("vls-no-fk", steering=preset("no-fk")),
        "vls-no-rbf": Method("vls-no-rbf", steering=preset("no-rbf")),
        "vls-no-adaptive": Method("vls-no-adaptive", controller=ControllerConfig(adaptive=False)),
        "vls-no-schmitt": Method("vls-no-schmitt", controller=ControllerConfig(schmitt=False)),
        # the paper's selection: the executed chunk drawn by the final FK weights (vls: argmax R)
        "vls-sample": Method("vls-sample", steering=preset("vls", selection="sample")),
    }
    if name not in table:
        raise MethodError(f"unknown method {name!r}; known: {', '.join(BASE_METHODS)}, "
                          "vls-pN (N particles)")
    return table[name]


def reads_keypoints(name: str) -> bool:
    """Whether the method steers from keypoints (`base` and `dynaguide` read none): episodes of
    the others are the same whichever `--keypoints` a run names, and resume as such."""
    method = get_method(name)
    return method.steered and method.program != "dynaguide"


def parse_methods(text: str, particles: str | None = None) -> list[str]:
    """`"base,vls"` plus a particle sweep `"1,2,5"` -> ["base", "vls", "vls-p1", ...]."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if particles:
        try:
            counts = [int(p) for p in particles.split(",") if p.strip()]
        except ValueError:
            raise MethodError(f"--particles must be integers, got {particles!r}") from None
        names += [f"vls-p{n}" for n in counts]
    if not names:
        raise MethodError("no methods given")
    for n in names:
        get_method(n)
    return list(dict.fromkeys(names))


def unlearned_prior(ckpt: Checkpoint, eta: float):
    """The checkpoint's sampler around the exact denoiser of N(0, I) over `[T, A]` chunks."""
    cfg = ckpt.config
    gm = GaussianMixture(torch.zeros(1, cfg.horizon, cfg.action_dim), [1.0], [1.0])
    if cfg.policy == "flow":
        net = MixtureVelocityNetwork(gm)
    else:
        net = MixtureEpsilonNetwork(gm, make_scheduler("ddpm", cfg.num_train_timesteps)
                                    .alphas_cumprod)
    return build_policy(cfg.replace(eta=eta), net)
