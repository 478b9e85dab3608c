"""A child process that runs one hostile reward program through `steer` per request.

`test_runtime.py` starts it with an address-space cap, so that a guard that has been removed
fails a test (MemoryError, a crash, a hang the parent times out) instead of taking the machine.
Request (a JSON line): {"source", "batch", "space": "delta" | "absolute", "timeout_s"}.
Answer (a JSON line): {"outcome": "returned" | "RewardError" | "rejected" | "crashed",
"message", "peak_mb" (peak resident memory during the request, MB, after a reset),
"kp_unchanged", "chunk_unchanged", "same_answer"}.
"""

from __future__ import annotations

import json
import os
import resource
import sys

import torch

from vls.policies import DiffusionPolicy, make_scheduler
from vls.policies.networks import TemporalConvDenoiser
from vls.rewards.decoding import AbsoluteEEF, DeltaEEF
from vls.rewards.program import compile_program
from vls.rewards.sandbox import RewardProgramError
from vls.steering import RewardError, preset, steer
from vls.steering.guidance import call_reward

HORIZON, CAP_MB = 16, 3072
KP = [[0.0, 0.6, 0.02], [0.1, 0.7, 0.1], [-0.1, 0.5, 0.05]]


def _peak_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024
    return 0.0


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _policy(action_dim: int) -> DiffusionPolicy:
    torch.manual_seed(0)
    net = TemporalConvDenoiser(action_dim, cond_dim=8, channels=(16, 32), emb_dim=16).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return DiffusionPolicy(net, make_scheduler("ddim"), 4, HORIZON, action_dim, eta=1.0)


POLICIES = {"delta": (_policy(7), DeltaEEF(action_dim=7, gripper_index=6)),
            "absolute": (_policy(4), AbsoluteEEF())}


def run(req: dict) -> dict:
    policy, space = POLICIES[req["space"]]
    batch = int(req["batch"])
    data = {"task": "attack", "keypoints": [{"id": i, "label": f"p{i}", "xyz": xyz}
                                            for i, xyz in enumerate(KP)],
            "stages": [{"name": "attack", "source": req["source"]}]}
    answer = {"kp_unchanged": True, "chunk_unchanged": True, "same_answer": True}
    try:
        program = compile_program(data, horizon=HORIZON, run_checks=False)
    except RewardProgramError as e:
        return answer | {"outcome": "rejected", "message": str(e), "peak_mb": 0.0}
    kp = program.keypoint_tensor()
    kp_before = kp.clone()
    reward = program.stage_reward(0, space, torch.tensor([0.0, 0.6, 0.2]), kp)
    cond = policy.encode(torch.zeros(8))
    chunk = torch.randn(batch, HORIZON, policy.action_dim,
                        generator=torch.Generator().manual_seed(1))
    chunk_before = chunk.clone()
    _reset_peak()
    base = _peak_mb()
    config = preset("vls", particles=batch, reward_timeout_s=float(req.get("timeout_s", 2.0)))
    try:
        # the same chunk twice, called as the steering loop calls a reward
        answers = [call_reward(reward, chunk, "raise", "on the test chunk", config.reward_timeout_s)
                   for _ in range(2)]
        answer["same_answer"] = all(isinstance(a, torch.Tensor) and torch.equal(a, answers[0])
                                    for a in answers)
        steer(policy, cond, reward, config, torch.Generator().manual_seed(0))
        outcome, message = "returned", ""
    except RewardError as e:
        outcome, message = "RewardError", str(e)
    except BaseException as e:
        outcome, message = "crashed", f"{type(e).__name__}: {e}"[:500]
    answer.update(outcome=outcome, message=message[:500], peak_mb=_peak_mb() - base,
                  kp_unchanged=bool(torch.equal(kp, kp_before)),
                  chunk_unchanged=bool(torch.equal(chunk, chunk_before)))
    return answer


def main() -> None:
    with open("/proc/self/statm") as f:
        used = int(f.read().split()[0]) * resource.getpagesize()
    limit = used + CAP_MB * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    torch.set_num_threads(1)
    out = sys.stdout
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115
    out.write("ready\n")
    out.flush()
    for line in sys.stdin:
        try:
            answer = run(json.loads(line))
        except BaseException as e:
            answer = {"outcome": "crashed", "message": f"{type(e).__name__}: {e}"[:500]}
        out.write(json.dumps(answer) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
