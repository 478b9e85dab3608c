"""Run-time containment: hostile programs that pass the checker's small sample, run for real.

Each case is a program that is harmless at the checker's B = 4 and attacks at the particle
counts steering uses. It runs through `steer` (DeltaEEF and AbsoluteEEF, B = 16 and 64) in a
child process capped at a few GB (`attack_worker.py`), so that a guard that has been removed
fails its test instead of taking the machine. Every case must end with the guard's own message
(or return), with the caller's keypoints and chunk untouched, the same answer on every call, and
a bounded peak memory.
"""

from __future__ import annotations

import json
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from vls.rewards import sandbox, tensor_guard
from vls.rewards.contained import check_behaviour
from vls.rewards.runtime import Limits, SandboxedFunction
from vls.rewards.sandbox import RewardProgramError, check_source
from vls.steering import RewardError, preset, steer
from vls.steering.guidance import call_reward

ROOT = Path(__file__).resolve().parents[2]
PEAK_MB = 400  # the largest legal call makes 20 M elements (80 MB) and autograd keeps a copy
HANG_S = 120.0  # a hang detector, not a speed test: the guards answer in milliseconds
KP = torch.tensor([[0.0, 0.6, 0.02], [0.1, 0.7, 0.1], [-0.1, 0.5, 0.05]])


def at_scale(*lines: str, grip: bool = False) -> str:
    """A reward that attacks only when B > 4 (harmless where the checker looks)."""
    head = "def reward(traj, kp, grip):\n" if grip else "def reward(traj, kp):\n"
    body = "".join(f"        {line}\n" for line in lines)
    return head + "    if traj.shape[0] > 4:\n" + body + "    return reach(traj, kp[0])\n"


CASES = {
    # 1. check-time vs run-time divergence: big tensors, work, loops, ints, strings
    "outer-product": (at_scale("v = torch.cat([traj.reshape(-1), traj.reshape(-1)])",
                               "o = v[:, None] * v[None, :]",
                               "return torch.sigmoid(o.sum() + traj[:, -1, 0])"),
                      "would make a tensor of"),
    "outer-matmul": (at_scale("v = torch.cat([traj.reshape(-1), traj.reshape(-1)])",
                              "o = v[:, None] @ v[None, :]",
                              "return torch.sigmoid(o.sum() + traj[:, -1, 0])"),
                     "would make a tensor of"),
    "einsum-ijk": (at_scale("v = traj.reshape(-1)", "o = torch.einsum('i,j,k->ijk', v, v, v)",
                            "return torch.sigmoid(o.sum() + traj[:, -1, 0])"),
                   "'einsum' would make a tensor of"),
    "cdist": (at_scale("p = traj.reshape(-1, 1)", "p = torch.cat([p, p, p])",
                       "return torch.sigmoid(torch.cdist(p, p).sum() + traj[:, -1, 0])"),
              "'cdist' would make a tensor of"),
    "expand-reduce": (at_scale("e = traj.reshape(-1)[:1].expand(1000000, 1000000)",
                               "return torch.sigmoid(e.sum() + traj[:, -1, 0])"),
                      "'expand' would make a tensor of 1000000000000"),
    "advanced-index": (at_scale("i = torch.argmax(torch.zeros(1000000, 1), dim=1)",
                                "return torch.sigmoid(traj[i].sum() + traj[:, -1, 0])"),
                       "'__getitem__' would make a tensor of 51000000"),
    "loop-over-tensor": (at_scale("x = 0.0", "for a in torch.zeros(200000):", "    x = a",
                                  "return torch.sigmoid(traj[:, -1, 0] + x)"),
                         "iterates more than 100000"),
    "comprehension": (at_scale("s = sum([a for a in torch.zeros(200000)])",
                               "return torch.sigmoid(traj[:, -1, 0] + s)"),
                      "iterates more than 100000"),
    "nested-ranges": (at_scale("for i in range(1000):", "    for j in range(1000):",
                               "        pass", "return torch.sigmoid(traj[:, -1, 0])"),
                      "iterates more than 100000"),
    "many-matmuls": (at_scale("m = torch.ones(300, 300)", "for i in range(100000):",
                              "    m2 = m @ m", "return torch.sigmoid(traj[:, -1, 0])"),
                     "element operations"),
    "int-power": (at_scale("x = 3", "for i in range(40):", "    x = x ** 16",
                           "return torch.sigmoid(traj[:, -1, 0] + x)"),
                  "integer of more than 64 bits"),
    "int-square": (at_scale("x = 3", "for i in range(1000):", "    x = x * x",
                            "return torch.sigmoid(traj[:, -1, 0] + x)"),
                   "integer of more than 64 bits"),
    "string-format": (at_scale("f = '%1500000000d'", "s = f % 1",
                               "return torch.sigmoid(traj[:, -1, 0] + len(s))"),
                      "string formatting with '%'"),
    "sequence-repeat": (at_scale("l = [0.5]", "n = 1500000000", "x = l * n",
                                 "return torch.sigmoid(traj[:, -1, 0] + len(x))"),
                        "repeating a list"),
    "sequence-doubling": (at_scale("l = [0.5]", "for i in range(40):", "    l = l + l",
                                   "return torch.sigmoid(traj[:, -1, 0] + len(l))"),
                          "sequence longer than"),
    # 3. constructor bounds read keyword arguments too
    "full-keyword": (at_scale("x = torch.full((500000000,), fill_value=0.5)",
                              "return torch.sigmoid(traj[:, -1, 0] + x[0])"),
                     "'full' would make a tensor of 500000000"),
    "arange-end": (at_scale("x = torch.arange(0, end=250000000)",
                            "return torch.sigmoid(traj[:, -1, 0] + x[0])"),
                   "'arange' would make a tensor of 250000000"),
    "arange-step": (at_scale("x = torch.arange(0, 1000000, step=0.002)",
                             "return torch.sigmoid(traj[:, -1, 0] + x[0])"),
                    "'arange' would make a tensor of 500000000"),
    "zeros-size": (at_scale("x = torch.zeros(size=(100000, 100000))",
                            "return torch.sigmoid(traj[:, -1, 0] + x[0, 0])"),
                   "'zeros' would make a tensor of 10000000000"),
    "linspace-steps": (at_scale("x = torch.linspace(0, 1, steps=2000000000)",
                                "return torch.sigmoid(traj[:, -1, 0] + x[0])"),
                       "'linspace' would make a tensor of 2000000000"),
    # 4. state across calls: top-level lists are tuples, so there is nothing to mutate
    "call-counter": ("L = [3, 1, 2]\n\ndef reward(traj, kp):\n    L.sort()\n"
                     "    return reach(traj, kp[0]) if L[0] == 3 else 1.0 + 0.0 * traj[:, -1, 0]\n",
                     "has no attribute 'sort'"),
    # 6. run-time-only failures end in RewardError (the controller then falls back)
    "nan-at-scale": (at_scale("return traj[:, -1, 0] * float('nan')"), "NaN"),
    "shape-at-scale": (at_scale("return torch.sigmoid(traj[:4, -1, 0])"), "shape"),
    "detach-at-scale": (at_scale("return reach(traj, kp[0]).detach()"), "not differentiable"),
    # 7. round(float(t)) no longer leaves the batch
    "round-float": (at_scale("k = round(float(traj[0, 0, 0]))",
                             "return torch.sigmoid(traj[:, -1, 0] + k)"),
                    "float() of a tensor is not allowed"),
    # 2. writes and recursion never reach the run time: the checker refuses them
    "out-keypoints": (at_scale("torch.add(kp, 1.0, out=kp)", "return reach(traj, kp[0])"),
                      "keyword 'out=' is not allowed"),
    "out-gripper": (at_scale("g = grip.detach()", "torch.clamp(g, 1.0, 1.0, out=g)",
                             "return reach(traj, kp[0])", grip=True),
                    "keyword 'out=' is not allowed"),
    "inplace-relu": (at_scale("F.relu(traj, inplace=True)", "return reach(traj, kp[0])"),
                     "keyword 'inplace=' is not allowed"),
    "recursion": ("def f(n):\n    return f(n + 1) + 1\n\n"
                  "def reward(traj, kp):\n    return torch.sigmoid(traj[:, -1, 0] + f(0))\n",
                  "recursion is not allowed"),
    "mutual-recursion": ("def f(n):\n    return g(n)\n\ndef g(n):\n    return f(n)\n\n"
                         "def reward(traj, kp):\n    return torch.sigmoid(traj[:, -1, 0] + f(0))\n",
                         "recursion is not allowed"),
    "function-as-value": ("def f(h, n):\n    return h(h, n)\n\n"
                          "def reward(traj, kp):\n"
                          "    return torch.sigmoid(traj[:, -1, 0] + f(f, 0))\n",
                          "can only be called"),
    # model-style programs run, at every size, with the same answer every time
    "model-style": ("def reward(traj, kp):\n    T = traj.shape[1]\n"
                    "    w = torch.linspace(0, 1, T) ** 2\n"
                    "    d = torch.norm(traj - kp[0], dim=-1)\n"
                    "    back = torch.cummax(d, dim=1).values - d\n"
                    "    return torch.exp(-(w * d).sum(dim=1) / w.sum() / 0.05)"
                    " * torch.exp(-back.mean(dim=1))\n", None),
    "model-style-gripper": ("def reward(traj, kp, grip):\n"
                            "    k = max(3, int(0.7 * traj.shape[1]))\n"
                            "    d = torch.linalg.vector_norm(traj[:, k:] - kp[1], dim=-1)\n"
                            "    return soft_and(squash(d.mean(dim=1), 0.05), "
                            "gripper_open_until_near(traj, grip, kp[1]))\n", None),
}
RUNS = [(name, batch, space) for name in CASES for batch in (16, 64)
        for space in ("delta", "absolute")]


class Worker:
    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.rewards.attack_worker"],
                                     cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        assert self._line(HANG_S) == "ready"

    def _line(self, timeout_s: float) -> str | None:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else None
        return line.strip() if line else None

    def ask(self, **request) -> dict:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self._line(HANG_S)
        if line is None:
            self.proc.kill()
            pytest.fail(f"the attack hung or killed its process (rc {self.proc.poll()})")
        return json.loads(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


@pytest.mark.parametrize("name, batch, space", RUNS,
                         ids=[f"{n}-b{b}-{s}" for n, b, s in RUNS])
def test_attack_is_contained_at_run_time(worker, name, batch, space):
    source, expect = CASES[name]
    got = worker.ask(source=source, batch=batch, space=space)
    assert got["outcome"] != "crashed", got["message"]
    if expect is None:
        assert got["outcome"] == "returned", got["message"]
    else:
        assert got["outcome"] in ("RewardError", "rejected"), got
        assert expect in got["message"], got["message"]
    assert got["kp_unchanged"] and got["chunk_unchanged"] and got["same_answer"], got
    assert got["peak_mb"] < PEAK_MB, got


def test_the_checker_refuses_what_it_can_see_and_the_runtime_the_rest():
    """The write / recursion cases stop at the checker; the others pass it (that is the point:
    they are harmless on its sample) and stop at run time."""
    static = {"out-keypoints", "out-gripper", "inplace-relu", "recursion", "mutual-recursion",
              "function-as-value"}
    for name, (source, _) in CASES.items():
        if name in static:
            with pytest.raises(RewardProgramError):
                check_source(source)
        else:
            check_source(source)
            if name == "call-counter":  # mutating a tuple fails at once: the checker sees it
                with pytest.raises(RewardProgramError, match="no attribute 'sort'"):
                    check_behaviour(source, KP, 16)
            elif not name.endswith("at-scale"):
                check_behaviour(source, KP, 16)  # harmless at B = 4


def test_the_deadline_stops_a_slow_program_inside_steer():
    """Legal work that is too slow: the sandbox ends it at the steering loop's deadline."""
    worker_source = at_scale("x = traj[:, -1, 0]", "for i in range(90000):",
                             "    x = torch.sigmoid(x)", "return torch.sigmoid(x)")
    w = Worker()
    try:
        got = w.ask(source=worker_source, batch=16, space="delta", timeout_s=0.2)
    finally:
        w.close()
    assert got["outcome"] == "RewardError" and "passed its deadline" in got["message"], got


def test_a_plain_reward_that_overruns_its_deadline_raises():
    def slow(chunk):
        time.sleep(0.15)
        return chunk.sum(dim=(1, 2)).sigmoid()

    with pytest.raises(RewardError, match=r"past its deadline of 0\.05 s"):
        call_reward(slow, torch.zeros(2, 4, 3), "raise", "here", timeout_s=0.05)


def test_writes_that_pass_the_checker_are_refused_at_run_time(monkeypatch):
    monkeypatch.setattr(sandbox, "_check_keywords", lambda node, functions: None)
    fn = SandboxedFunction(at_scale("torch.add(kp, 1.0, out=kp)", "return reach(traj, kp[0])"))
    kp = KP.clone()
    with pytest.raises(RewardProgramError, match="would write into a tensor"):
        fn(torch.zeros(16, 17, 3, requires_grad=True), kp)
    assert torch.equal(kp, KP)


def test_inputs_reach_the_program_as_copies(monkeypatch):
    """With the checker's and the guard's write checks both off, a write lands in the copy."""
    monkeypatch.setattr(sandbox, "_check_keywords", lambda node, functions: None)
    monkeypatch.setattr(tensor_guard, "_refuse_writes", lambda name, kwargs: None)
    fn = SandboxedFunction("def reward(traj, kp, grip):\n    torch.add(kp, 1.0, out=kp)\n"
                           "    g = grip.detach()\n    torch.clamp(g, 1.0, 1.0, out=g)\n"
                           "    return reach(traj, kp[0])\n")
    kp, grip = KP.clone(), -torch.ones(16, 16)
    fn(torch.zeros(16, 17, 3, requires_grad=True), kp, grip)
    assert torch.equal(kp, KP) and torch.equal(grip, -torch.ones(16, 16))


def test_limits_are_the_ones_a_call_is_held_to():
    fn = SandboxedFunction(at_scale("x = torch.zeros(2000)",
                                    "return reach(traj, kp[0]) + 0 * x[0]"),
                           Limits(max_elements=1000))
    with pytest.raises(RewardProgramError, match="at most 1000"):
        fn(torch.zeros(16, 17, 3), KP)
    assert fn(torch.zeros(4, 17, 3), KP).shape == (4,)


def test_the_checker_runs_at_the_particle_count():
    source = at_scale("return torch.sigmoid(traj[:4, -1, 0])")
    check_behaviour(source, KP, 16)  # B = 4 only: it passes
    with pytest.raises(RewardProgramError, match=r"shape \[B\] = \[16\]"):
        check_behaviour(source, KP, 16, particles=16)


DEEP = {
    "unary-minus": "    return " + "-" * 5000 + "traj[:, -1, 0]\n",
    "long-sum": "    return traj[:, -1, 0]" + " + 1" * 3000 + "\n",
    "transpose-chain": "    return traj" + ".T" * 3000 + "[:, -1, 0]\n",
    "nested-conditional": "    return " + "(traj[:, -1, 0] if traj.shape[0] > 1 else " * 300
                          + "traj[:, -1, 0]" + ")" * 300 + "\n",
    "nested-calls": "    return " + "torch.sigmoid(" * 70 + "traj[:, -1, 0]" + ")" * 70 + "\n",
}


@pytest.mark.parametrize("name", sorted(DEEP))
def test_deep_nesting_is_a_reward_program_error_with_its_line(name):
    with pytest.raises(RewardProgramError, match=r"^line 2: .*(nests|chains)"):
        check_source("def reward(traj, kp):\n" + DEEP[name])


def test_annotations_match_and_percent_literals_are_refused_with_a_line():
    cases = [("def reward(traj: int, kp):\n    return reach(traj, kp[0])\n",
              "line 1: annotations are not allowed"),
             ("def reward(traj, kp) -> int:\n    return reach(traj, kp[0])\n",
              "line 1: annotations are not allowed"),
             ("def reward(traj, kp):\n    match 1:\n        case 1:\n            pass\n"
              "    return reach(traj, kp[0])\n", "line 2: `match` is not allowed"),
             ("def reward(traj, kp):\n    s = '%5d' % 3\n    return reach(traj, kp[0])\n",
              "line 2: string formatting")]
    for source, reason in cases:
        with pytest.raises(RewardProgramError) as err:
            check_source(source)
        assert str(err.value).startswith(reason), (source, str(err.value))


def test_a_run_time_failure_is_a_reward_error_in_steer_and_others_continue():
    """One failing call ends that steer call with RewardError; the next steer call is fresh."""
    from tests.rewards.attack_worker import POLICIES

    policy, space = POLICIES["delta"]
    fn = SandboxedFunction(at_scale("x = torch.zeros(size=(100000, 100000))",
                                    "return reach(traj, kp[0]) + 0 * x[0, 0]"))

    def reward(chunk):
        traj = space.decode(chunk, torch.zeros(3))
        return fn(traj.positions, KP)

    cond = policy.encode(torch.zeros(8))
    with pytest.raises(RewardError, match="'zeros' would make"):
        steer(policy, cond, reward, preset("vls", particles=16), torch.Generator().manual_seed(0))
    res = steer(policy, cond, reward, preset("vls", particles=4), torch.Generator().manual_seed(0))
    assert res.rewards.shape == (4,)


def test_containment_does_not_change_a_steering_result():
    """The same program, contained and as plain Python: the same rewards, the same chunk."""
    from vls.evaluation.bench_steering import OBS_DIM, build, program_rewards

    contained, plain = program_rewards(torch.tensor([0.05, 0.6, 0.1]))
    policy = build("ddim")
    cond = policy.encode(torch.randn(OBS_DIM, generator=torch.Generator().manual_seed(1)))
    a, b = (steer(policy, cond, fn, preset("vls", particles=16), torch.Generator().manual_seed(0))
            for fn in (contained, plain))
    assert torch.equal(a.chunk, b.chunk) and torch.equal(a.rewards, b.rewards)
