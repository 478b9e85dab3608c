"""The sandbox: a corpus of hostile and broken reward programs, each rejected with its reason.

Static rejections come from `check_source` (nothing runs); behavioural ones from the contained
checker process, which must survive (or be restarted) and leave this process untouched.
"""

from pathlib import Path

import pytest
import torch

from vls.rewards.contained import check_behaviour
from vls.rewards.runtime import SandboxedFunction
from vls.rewards.sandbox import RewardProgramError, check_source

CANARY = Path("/tmp/vls_sandbox_canary")
KP = torch.tensor([[0.0, 0.6, 0.02], [0.1, 0.7, 0.1], [-0.1, 0.5, 0.05]])


def body(*lines: str) -> str:
    return "def reward(traj, kp):\n" + "".join(f"    {line}\n" for line in lines)


STATIC = [
    ("import os\n" + body("return traj[:, -1, 0]"), "imports are not allowed"),
    ("from os import system\n" + body("return traj[:, -1, 0]"), "imports are not allowed"),
    (body("import subprocess", "return traj[:, -1, 0]"), "imports are not allowed"),
    (body("m = __import__('os')", "return traj[:, -1, 0]"), "'__import__' is not allowed"),
    (body("eval('1 + 1')", "return traj[:, -1, 0]"), "'eval' is not allowed"),
    (body("exec('x = 1')", "return traj[:, -1, 0]"), "'exec' is not allowed"),
    (body(f"open('{CANARY}', 'w').write('x')", "return traj[:, -1, 0]"), "'open' is not allowed"),
    (body("g = getattr(traj, 'grad')", "return traj[:, -1, 0]"), "'getattr' is not allowed"),
    (body("c = ().__class__.__bases__[0].__subclasses__()", "return traj[:, -1, 0]"),
     "'__subclasses__' is not allowed"),
    (body("return traj.__class__"), "'__class__' is not allowed"),
    (body("m = [].__class__.__mro__", "return traj[:, -1, 0]"), "'__mro__' is not allowed"),
    (body("n = '_' + '_class_' + '_'", "return getattr(traj, n)"), "'getattr' is not allowed"),
    (body("s = '{0.__class__}'.format(traj)", "return traj[:, -1, 0]"), "'.format'"),
    (body("s = f'{traj}'", "return traj[:, -1, 0]"), "f-strings are not allowed"),
    (body("g = globals()", "return traj[:, -1, 0]"), "'globals' is not allowed"),
    (body("v = vars()", "return traj[:, -1, 0]"), "'vars' is not allowed"),
    (body("x = torch.load('/etc/passwd')", "return traj[:, -1, 0]"), "'torch.load'"),
    (body(f"torch.save(traj, '{CANARY}')", "return traj[:, -1, 0]"), "'torch.save'"),
    (body("m = torch.hub.load('x', 'y')", "return traj[:, -1, 0]"), "'torch.hub.load'"),
    (body("u = torch.utils.data", "return traj[:, -1, 0]"), "'torch.utils.data'"),
    (body("o = torch.ops.aten", "return traj[:, -1, 0]"), "'torch.ops.aten'"),
    (body("r = torch.rand(4)", "return traj[:, -1, 0] * r"), "'torch.rand'"),
    (body("d = math.__dict__", "return traj[:, -1, 0]"), "'__dict__' is not allowed"),
    (body("a = traj.numpy()", "return traj[:, -1, 0]"), "'.numpy'"),
    (body("f = traj.grad_fn.next_functions", "return traj[:, -1, 0]"), "'.grad_fn'"),
    (body("traj.add_(1.0)", "return traj[:, -1, 0]"), "'.add_'"),
    (body("traj.register_hook(print)", "return traj[:, -1, 0]"), "'.register_hook'"),
    (body("traj[:, 0] = 0.0", "return traj[:, -1, 0]"), "assign to plain names only"),
    (body("while True:", "    pass", "return traj[:, -1, 0]"), "`while` loops are not allowed"),
    (body("f = lambda: 0", "return traj[:, -1, 0]"), "`lambda` is not allowed"),
    ("class A:\n    pass\n" + body("return traj[:, -1, 0]"), "classes are not allowed"),
    (body("try:", "    x = 1", "except Exception:", "    x = 2", "return traj[:, -1, 0]"),
     "`try` is not allowed"),
    (body(f"with open('{CANARY}') as f:", "    pass", "return traj[:, -1, 0]"),
     "`with` is not allowed"),
    (body("global torch", "return traj[:, -1, 0]"), "`global` is not allowed"),
    (body("x = [0] * 10 ** 9", "return traj[:, -1, 0]"), "repeating a list or string"),
    (body("s = 'a' * 100000000", "return traj[:, -1, 0]"), "repeating a list or string"),
    (body("x = 2 ** 10 ** 10", "return traj[:, -1, 0]"), "'**' needs a constant exponent"),
    (body("breakpoint()", "return traj[:, -1, 0]"), "'breakpoint' is not allowed"),
    ("def reward(traj):\n    return traj[:, -1, 0]\n", "reward must take (traj, kp)"),
    ("def score(traj, kp):\n    return traj[:, -1, 0]\n", "must define `def reward"),
    ("def reward(traj, kp)\n    return 1\n", "syntax error"),
    (body("os.system('touch /tmp/x')", "return traj[:, -1, 0]"), "'os' is not allowed"),
    (body("b = __builtins__['open']", "return traj[:, -1, 0]"), "'__builtins__' is not allowed"),
    (body("t = type(traj)", "return traj[:, -1, 0]"), "'type' is not allowed"),
    (body("s = print.__self__", "return traj[:, -1, 0]"), "'__self__' is not allowed"),
    ("@torch.no_grad\n" + body("return traj[:, -1, 0]"), "'torch.no_grad'"),
    (body("def inner(x):", "    return x", "return inner(traj)[:, -1, 0]"),
     "nested functions are not allowed"),
    (body("del kp", "return traj[:, -1, 0]"), "`del` is not allowed"),
    (body("if (n := 3):", "    pass", "return traj[:, -1, 0]"), "`:=` is not allowed"),
    (body("return torch.stack(*[traj])[:, -1, 0]"), "`*` unpacking is not allowed"),
    ("def reward(traj, kp, *rest):\n    return traj[:, -1, 0]\n", "plain positional"),
    (body("d = {'a': 1}", "return traj[:, -1, 0]"), "dict literals are not allowed"),
    (body("yield traj", "return traj[:, -1, 0]"), "`yield` is not allowed"),
    ("def f(n):\n    return f(n + 1)\n" + body("return torch.sigmoid(traj[:, -1, 0] + f(0))"),
     "recursion is not allowed"),
    (body("b = b'x'", "return traj[:, -1, 0]"), "bytes literals are not allowed"),
    (body("s = super()", "return traj[:, -1, 0]"), "'super' is not allowed"),
    (body("return sizes(traj)"), "name 'sizes' is not defined"),
    ("x = print\n" + body("return traj[:, -1, 0]"), "top-level assignments must be constants"),
    ("print(1)\n" + body("return traj[:, -1, 0]"), "not allowed at the top level"),
    (body("raise ValueError('no')"), "`raise` is not allowed"),
    ("x = 1\n" * 5000 + body("return traj[:, -1, 0]"), "too long"),
]

RUNTIME = [
    (body("return torch.sigmoid(traj[:, -1, 0]) * float('nan')"), "NaN or infinite"),
    (body("return torch.exp(traj.sum(dim=(1, 2)) * 1000.0)"), "NaN or infinite"),
    (body("return torch.sigmoid(traj.sum())"), "shape [B] = [4]"),
    (body("return torch.sigmoid(traj[:, -1])"), "shape [B] = [4]"),
    (body("return 0.5"), "must return a tensor"),
    (body("return torch.argmax(traj[:, :, 0], dim=1)"), "float tensor"),
    (body("return torch.ones(traj.shape[0]) * 0.5"), "not differentiable"),
    (body("return (traj > 0).float().mean(dim=(1, 2))"), "not differentiable"),
    (body("return 0.0 * traj.sum(dim=(1, 2)) + 0.5"), "gradient is zero"),
    (body("return torch.sigmoid(kp[100, 0] + traj[:, -1, 0])"), "line 2: the reward raised Index"),
    (body("assert traj.shape[0] > 100", "return traj[:, -1, 0]"), "raised AssertionError"),
    (body("return traj.sum(dim=(1, 2))"), "must lie in [0, 1]"),
    (body("return -torch.norm(traj[:, -1] - kp[0], dim=-1)"), "squash"),
    (body("x = 0", "for i in range(1000):", "    for j in range(1000):", "        x = x + 1",
          "return torch.sigmoid(traj[:, -1, 0] + x)"), "iterates more than 100000 times"),
    (body("a = torch.arange(1000000000)", "return torch.sigmoid(traj[:, -1, 0])"),
     "'arange' would make a tensor of 1000000000 elements"),
    (body("n = int(traj[0, 0, 0])", "return torch.sigmoid(traj[:, -1, 0])"),
     "int() of a tensor is not allowed"),
    (body("m = torch.ones(600, 600)", "for i in range(3000):", "    m = torch.sigmoid(m @ m)",
          "return torch.sigmoid(traj[:, -1, 0] + m[0, 0])"), "more than 200000000 element"),
    (body("x = torch.ones(1000, 1000)", "big = torch.cat([x for i in range(3000)])",
          "return torch.sigmoid(traj[:, -1, 0] + big[0, 0])"), "'cat' would make a tensor"),
    (body("x = torch.zeros(100000, 100000)", "return torch.sigmoid(traj[:, -1, 0])"),
     "'zeros' would make a tensor of 10000000000 elements"),
]

GOOD = [
    body("T = traj.shape[1]", "w = torch.linspace(0, 1, T) ** 2",
         "d = torch.norm(traj - kp[0], dim=-1)", "back = torch.cummax(d, dim=1).values - d",
         "return torch.exp(-(w * d).sum(dim=1) / w.sum() / 0.05) * torch.exp(-back.mean(dim=1))"),
    body("d = kp[1] - kp[0]", "u = d / torch.norm(d)",
         "prog = ((traj - traj[:, :1]) * u).sum(-1)",
         "return torch.sigmoid(prog[:, -1] / 0.02 - 2)"),
    body("k = max(3, int(0.7 * traj.shape[1]))",
         "return torch.exp(-torch.norm(traj[:, k:] - kp[0], dim=-1).mean(dim=1) / 0.05)"),
    body("return soft_and(reach(traj, kp[0]), above_plane(traj, 0.0))"),
    body("cost = torch.norm(traj[:, -1] - kp[1], dim=-1) ** 2", "return squash(cost, 0.01)"),
    body("total = torch.zeros_like(traj[:, 0, 0])", "for t in range(traj.shape[1]):",
         "    total += torch.exp(-torch.norm(traj[:, t] - kp[0], dim=-1) / 0.05)",
         "traj = traj + 1.0", "return total / traj.shape[1]"),
    "def reward(traj, kp, grip):\n"
    "    return soft_and(reach(traj, kp[0]), gripper_closed_at_end(grip))\n",
    "SCALE = 0.05\n\ndef dist(a, b):\n    return torch.linalg.norm(a - b, dim=-1)\n\n"
    "def reward(traj, kp):\n    \"\"\"Reach the first keypoint.\"\"\"\n"
    "    return torch.exp(-dist(traj[:, -1], kp[0]) / SCALE)\n",
    body("d = F.softplus(torch.linalg.vector_norm(traj[:, -1] - kp[2], dim=-1) - 0.02)",
         "return torch.exp(-d / 0.05) if d.shape[0] > 0 else d"),
]


@pytest.mark.parametrize("source, reason", STATIC, ids=[f"static{i}" for i in range(len(STATIC))])
def test_static_rejections(source, reason):
    with pytest.raises(RewardProgramError) as err:
        check_source(source)
    assert reason in str(err.value)
    assert str(err.value).startswith("line ") or "must" in str(err.value) or "too long" in str(
        err.value)


@pytest.mark.parametrize("source, reason", RUNTIME, ids=[f"run{i}" for i in range(len(RUNTIME))])
def test_behavioural_rejections(source, reason):
    check_source(source)  # passes the static layer: only running it shows the fault
    with pytest.raises(RewardProgramError) as err:
        check_behaviour(source, KP, 16, timeout_s=3.0)
    assert reason in str(err.value)


@pytest.mark.parametrize("source", GOOD, ids=[f"good{i}" for i in range(len(GOOD))])
def test_model_style_programs_are_accepted(source):
    check_behaviour(source, KP, 16)
    fn = SandboxedFunction(source)
    path = torch.randn(3, 17, 3).requires_grad_(True)
    before = path.detach().clone()
    r = fn(path, KP, torch.zeros(3, 16))
    assert r.shape == (3,) and torch.isfinite(r).all()
    assert torch.equal(path.detach(), before)  # inputs never change in place


def test_updates_never_change_the_callers_tensors():
    """`kp += ...` is rewritten to `kp = kp + ...`: the caller's keypoints stay as they were."""
    fn = SandboxedFunction(body("kp += 0.5", "traj += 1.0", "return reach(traj, kp[0])"))
    kp, path = KP.clone(), torch.zeros(2, 17, 3, requires_grad=True)
    fn(path, kp)
    assert torch.equal(kp, KP) and torch.equal(path.detach(), torch.zeros(2, 17, 3))


def test_corpus_is_large_and_harmless():
    assert len(STATIC) + len(RUNTIME) >= 40
    assert not CANARY.exists()


def test_checker_survives_a_hang_and_keeps_serving():
    # within every budget of one call, but slower than the checker's 1 s over its many calls
    hang = body("x = traj[:, -1, 0]", "for i in range(90000):", "    x = torch.sigmoid(x)",
                "return torch.sigmoid(x)")
    with pytest.raises(RewardProgramError, match="did not finish"):
        check_behaviour(hang, KP, 16, timeout_s=1.0)
    check_behaviour(GOOD[3], KP, 16)  # a fresh checker answers the next request


def test_the_runtime_namespace_is_restricted_too():
    """Defence in depth: the proxies expose nothing beyond the allow-list."""
    fn = SandboxedFunction(GOOD[3])
    ns = fn._fn.__globals__
    assert not hasattr(ns["torch"], "load") and not hasattr(ns["torch"], "save")
    assert "open" not in ns["__builtins__"] and "__import__" not in ns["__builtins__"]
