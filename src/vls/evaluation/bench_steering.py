"""`vls bench steering`: per-chunk latency of the unsteered and the steered sampler.

A small 1-D temporal-convolution denoiser (random weights: latency does not depend on them),
horizon 16, action dim 7 (delta xyz, delta rotation, gripper), a 32-dim observation condition;
10 DDIM steps (eta 0) and 10 flow steps (eta 0.5, the stochastic variant, so FK has diversity).
The reward is of the kind reward programs produce: the chunk decoded to an end-effector path
(cumulative sum of 1 cm per unit delta-xyz action from the current position) and scored by the
distance of its end point to a target, R = exp(-d / 0.05 m).

`steer_b16_program_ms` steers with a reward *program* instead: the offline compiler's "carry"
stage (three primitives, a keypoint offset) run through the sandbox with its run-time
containment (`vls.rewards.runtime`); `steer_b16_plain_ms` runs the same source as plain Python,
uncontained. `containment` is their ratio: what bounding every call costs.

All timings of one sampler are interleaved round-robin in one run, and the median is reported,
so the ratios (`overhead`, `denoiser_calls_ratio`, `containment`) compare like with like on a
noisy machine.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable

import torch
from torch import Tensor
from tqdm import tqdm

from vls.policies import DiffusionPolicy, FlowMatchingPolicy, make_scheduler
from vls.policies.networks import TemporalConvDenoiser
from vls.rewards import primitives
from vls.rewards.decoding import DeltaEEF
from vls.rewards.runtime import SandboxedFunction
from vls.steering import preset, steer

HORIZON, ACTION_DIM, OBS_DIM, STEPS, PARTICLES = 16, 7, 32, 10, 16


def path_to_point_reward(start: Tensor, target: Tensor, step_m: float = 0.01,
                         scale_m: float = 0.05) -> Callable[[Tensor], Tensor]:
    """R(chunk [B, T, 7]) -> [B]: exp(-||end of the decoded path - target|| / scale_m)."""

    def reward(chunk: Tensor) -> Tensor:
        path = start + step_m * torch.cumsum(chunk[..., :3].clamp(-1, 1), dim=1)  # [B, T, 3] m
        return torch.exp(-(path[:, -1] - target).norm(dim=-1) / scale_m)

    return reward


# the offline compiler's carry stage for "put the red cube on the blue cube"
PROGRAM = ("def reward(traj, kp, grip):\n"
           "    return soft_and(reach(traj, kp[1] + torch.tensor([0.000, 0.000, 0.100])), "
           "above_plane(traj[:, 1:], kp[1][2] + 0.02), gripper_held_closed(grip))\n")
KEYPOINTS = torch.tensor([[0.05, 0.6, 0.02], [-0.1, 0.6, 0.02]])  # [K, 3] m


def program_rewards(start: Tensor) -> tuple[Callable[[Tensor], Tensor], Callable[[Tensor], Tensor]]:
    """(contained, plain): PROGRAM over chunks decoded from `start` [3] m, through the sandbox
    and as plain Python (the same source, trusted here because it is this module's constant)."""
    space = DeltaEEF(action_dim=ACTION_DIM, gripper_index=ACTION_DIM - 1)
    sandboxed = SandboxedFunction(PROGRAM)
    namespace = {"torch": torch, **primitives.PRIMITIVES}
    exec(PROGRAM, namespace)  # a constant of this module, not untrusted input
    plain = namespace["reward"]

    def contained(chunk: Tensor) -> Tensor:
        traj = space.decode(chunk, start)
        return sandboxed(traj.positions, KEYPOINTS, traj.gripper)

    def uncontained(chunk: Tensor) -> Tensor:
        traj = space.decode(chunk, start)
        return plain(traj.positions, KEYPOINTS, traj.gripper)

    return contained, uncontained


def build(sampler: str, seed: int = 0) -> DiffusionPolicy | FlowMatchingPolicy:
    torch.manual_seed(seed)
    flow = sampler == "flow"
    net = TemporalConvDenoiser(ACTION_DIM, cond_dim=OBS_DIM,
                               time_scale=1000.0 if flow else 1.0).eval()
    for p in net.parameters():
        p.requires_grad_(False)  # frozen, as a deployed policy is
    if flow:
        return FlowMatchingPolicy(net, STEPS, HORIZON, ACTION_DIM, eta=0.5)
    return DiffusionPolicy(net, make_scheduler("ddim"), STEPS, HORIZON, ACTION_DIM, eta=0.0)


def bench_sampler(sampler: str, repeats: int, warmup: int = 3,
                  bar: tqdm | None = None) -> dict[str, float]:
    policy = build(sampler)
    obs = torch.randn(OBS_DIM, generator=torch.Generator().manual_seed(1))
    reward = path_to_point_reward(torch.zeros(3), torch.tensor([0.06, -0.04, 0.03]))
    contained, plain = program_rewards(torch.tensor([0.05, 0.6, 0.1]))
    cfg = preset("vls", particles=PARTICLES)
    full = cfg.replace(backprop_denoiser=True)
    g = torch.Generator().manual_seed(0)
    calls = {}
    rewards = {"base": [], "steer": []}

    def base(batch: int) -> Callable[[], None]:
        def run() -> None:
            x = policy.sample(policy.encode(obs), batch, g)
            if batch == PARTICLES:
                rewards["base"].append(float(reward(x).mean()))
        return run

    def steered(config, key: str, fn: Callable[[Tensor], Tensor] = reward) -> Callable[[], None]:
        def run() -> None:
            res = steer(policy, policy.encode(obs), fn, config, g)
            calls[key] = res.denoiser_calls
            if key == "steer":
                rewards["steer"].append(float(res.rewards.mean()))
        return run

    runs = {"base_b1_ms": base(1), "base_b16_ms": base(PARTICLES),
            "steer_b16_ms": steered(cfg, "steer"), "steer_b16_full_ms": steered(full, "full"),
            "steer_b16_program_ms": steered(cfg, "program", contained),
            "steer_b16_plain_ms": steered(cfg, "plain", plain)}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for r in range(warmup + repeats):
        for key, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            if r >= warmup:
                times[key].append(1e3 * (time.perf_counter() - t0))
        if bar is not None:
            bar.update(1)
    out = {k: statistics.median(v) for k, v in times.items()}
    ratio = calls["steer"] / policy.num_steps
    out["denoiser_calls_ratio"] = ratio
    out["overhead"] = out["steer_b16_ms"] / (out["base_b16_ms"] * ratio)
    out["containment"] = out["steer_b16_program_ms"] / out["steer_b16_plain_ms"]
    out["reward_base_b16"] = statistics.mean(rewards["base"])
    out["reward_steer_b16"] = statistics.mean(rewards["steer"])
    return out


def trace_plots(out_dir: str, seed: int = 0) -> list[str]:
    """One steered chunk per sampler, its trace drawn to `out_dir/trace_<sampler>.png`."""
    from vls.evaluation.plots import plot_trace

    reward = path_to_point_reward(torch.zeros(3), torch.tensor([0.06, -0.04, 0.03]))
    paths = []
    for sampler in ("ddim", "flow"):
        policy = build(sampler)
        obs = torch.randn(OBS_DIM, generator=torch.Generator().manual_seed(1))
        res = steer(policy, policy.encode(obs), reward, preset("vls", particles=PARTICLES),
                    torch.Generator().manual_seed(seed))
        chosen = float(res.rewards[res.index])
        title = f"vls preset, {sampler}, B={PARTICLES}: chosen R = {chosen:.2f}"
        paths.append(str(plot_trace(res, os.path.join(out_dir, f"trace_{sampler}.png"), title)))
    return paths


def machine() -> dict[str, object]:
    return {"platform": platform.platform(), "processor": platform.processor() or "unknown",
            "cpus": os.cpu_count(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads()}


def run(repeats: int = 20, warmup: int = 3, progress: bool = False) -> dict[str, object]:
    """`{"ddim": {...}, "flow": {...}, "machine": {...}, "settings": {...}}`."""
    samplers = ("ddim", "flow")
    with tqdm(total=len(samplers) * (warmup + repeats), desc="bench steering", unit="round",
              disable=not progress) as bar:
        results: dict[str, object] = {s: bench_sampler(s, repeats, warmup, bar) for s in samplers}
    params = sum(p.numel() for p in build("ddim").network.parameters())
    results["settings"] = {"horizon": HORIZON, "action_dim": ACTION_DIM, "obs_dim": OBS_DIM,
                           "steps": STEPS, "particles": PARTICLES, "repeats": repeats,
                           "denoiser_parameters": params, "preset": "vls",
                           "mcmc": {"ddim": 4, "flow": 1}}
    results["machine"] = machine()
    return results


def format_table(results: dict[str, object]) -> str:
    cols = ["base_b1_ms", "base_b16_ms", "steer_b16_ms", "steer_b16_full_ms",
            "denoiser_calls_ratio", "overhead", "reward_base_b16", "reward_steer_b16",
            "steer_b16_program_ms", "steer_b16_plain_ms", "containment"]
    lines = [f"{'sampler':8s}" + "".join(f"{c:>21s}" for c in cols)]
    for s in ("ddim", "flow"):
        row = results[s]
        lines.append(f"{s:8s}" + "".join(f"{row[c]:21.3f}" for c in cols))
    m = results["machine"]
    lines.append(f"machine: {m['platform']}, {m['cpus']} CPUs, torch {m['torch']} "
                 f"({m['torch_threads']} threads); {results['settings']['repeats']} repeats, "
                 "median ms per chunk")
    return "\n".join(lines)
