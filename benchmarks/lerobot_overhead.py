"""Steering overhead on a small LeRobot DiffusionPolicy: time per action chunk, side by side.

    .venv-lerobot/bin/python benchmarks/lerobot_overhead.py [--rounds 15] [--out FILE.md]

Rows (each timed as one `select_action` that samples a chunk, after `reset()`):
  lerobot         the policy's own conditional_sample (no vls)
  vls base B=1    attached, guidance off, one particle (bit-identical to lerobot's)
  vls guided B=8  8 particles, reward gradient at x0_hat, no MCMC / FK
  vls full B=8    the `vls` preset: guidance, repulsion, inner MCMC (M = 4), FK resampling
                  (DDIM eta = 0.5, the stochastic variant FK needs)
Rounds interleave the rows, so load from other processes hits all of them alike; the table gives
the median over rounds and its ratio to the `lerobot` row.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

import vls.policies.lerobot as vlr
import vls.steering.lerobot as vsl
from vls.steering import preset


def build_policy(seed: int = 0):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (7,)),
                        "observation.environment_state": PolicyFeature(FeatureType.ENV, (9,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        horizon=16, n_obs_steps=2, n_action_steps=8, down_dims=(64, 128, 256),
        diffusion_step_embed_dim=64, num_inference_steps=10, num_train_timesteps=100,
        noise_scheduler_type="DDIM", device="cpu")
    torch.manual_seed(seed)
    policy = DiffusionPolicy(cfg).eval()
    stats = {k: {"min": -torch.ones(n), "max": torch.ones(n)}
             for k, n in (("observation.state", 7), ("observation.environment_state", 9),
                          ("action", 7))}
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    return policy, pre, post


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--out", help="also write the markdown table here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    policy, pre, post = build_policy()
    params = sum(p.numel() for p in policy.parameters())
    target = torch.full((7,), 0.5)

    def reward(actions):
        return torch.exp(-(actions[:, :, :3] - target[:3]).pow(2).sum(-1).mean(-1))

    batch = pre({"observation.state": torch.randn(1, 7),
                 "observation.environment_state": torch.randn(1, 9)})
    rows = {
        "lerobot": None,
        "vls base B=1": (preset("base"), 0.0),
        "vls guided B=8": (preset("base", particles=8, guidance_scale=1.0), 0.0),
        "vls full B=8": (preset("vls", particles=8), 0.5),
    }
    times: dict[str, list[float]] = {k: [] for k in rows}
    calls: dict[str, int] = {"lerobot": 10}

    def one_chunk() -> float:
        policy.reset()
        t0 = time.perf_counter()
        policy.select_action(dict(batch))
        return time.perf_counter() - t0

    for r in range(args.rounds + 1):  # round 0 warms up
        for name, spec in rows.items():
            if spec is None:
                dt = one_chunk()
            else:
                with vsl.attach(policy, reward, spec[0], postprocessor=post,
                                eta=spec[1]) as steering:
                    dt = one_chunk()
                    calls[name] = steering.last_results[0].denoiser_calls
            if r > 0:
                times[name].append(dt)

    base = statistics.median(times["lerobot"])
    lines = [
        f"Machine: {os.cpu_count()}-core CPU ({cpu_name()}), no GPU; "
        f"{torch.get_num_threads()} torch thread(s), torch {torch.__version__}, "
        f"lerobot {vlr.__version_lerobot__}, Python {platform.python_version()}.",
        f"Policy: LeRobot DiffusionPolicy, state-only, {params / 1e6:.2f}M parameters, "
        "down_dims (64, 128, 256), horizon 16, DDIM 10 steps; "
        f"median of {args.rounds} interleaved rounds.",
        "",
        "| sampler | denoiser calls | ms / chunk | ratio to lerobot |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name in rows:
        med = statistics.median(times[name])
        lines.append(f"| {name} | {calls[name]} | {med * 1e3:.1f} | {med / base:.2f}x |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
