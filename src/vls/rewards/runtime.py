"""Run-time containment of reward programs: every call is bounded by construction.

A checked program (`vls.rewards.sandbox.check_source`) runs here, inside the denoising loop, with
B = 10 to 64 particles and at the policy's horizon: sizes the checker never saw. Nothing below
trusts the checker's sample; each call is bounded as it runs.

Why in-process, with a `TorchFunctionMode`, and not in a worker process with OS limits: a reward
runs 40 to 80 times per chunk and its gradient must flow back into the chunk through autograd.
A worker would ship the path and its gradient over a pipe on every call and serialise the
server's concurrent sessions on one process; the mode costs a few microseconds per tensor
operation (BENCHMARKS.md, `vls bench steering`: `steer_b16_program_ms`). The check-time process
(`vls.rewards.contained`) keeps its OS memory cap as a second wall.

What bounds one call (`Limits`):
- Tensor work. `Guard` (`vls.rewards.tensor_guard`) is active for the whole call (the program
  and the primitives it calls) and sees every torch function, tensor method and operator
  *before* it runs. From the
  arguments' shapes it bounds the result: broadcasting, concatenation, `expand`, factories
  (positional and keyword sizes), advanced indexing and contractions (matmul, einsum, cdist:
  shapes from a dry run on the meta device, multiply-adds counted as work). No tensor may hold
  more than `max_elements` elements (views included: an `expand` to 10^12 elements is refused
  although it allocates nothing); one call may produce at most `call_elements` elements and do
  at most `call_work` element-operations. `out=`, `inplace=` and in-place methods are refused
  here as well as by the checker.
- Time. The deadline (the steering loop's, `vls.steering.deadline`, else `timeout_s`) is
  checked before every tensor operation and loop iteration. No single operation can exceed the
  work budget and code without loops runs once per source line, so a call ends soon after.
- Python. Every `for` and comprehension iterates through `__vls_iter`, charged to `iterations`;
  builtins that iterate (`list`, `sum`, `min`, `max`, `zip`, `enumerate`, ...) charge what they
  iterate; every binary operator goes through `__vls_arith`: Python ints stay within `int_bits`,
  sequences are never repeated with `*` nor grown past `sequence` items, and strings are never
  `%`-formatted. Recursion is refused by the checker (no cycles in the call graph).
- Inputs and state. The program receives copies of the path, keypoints and gripper command (the
  path's copy is differentiable), so nothing it does reaches the caller's tensors, the
  particles or the executed chunk. Module-level values are constants (lists become tuples) and
  a function cannot rebind globals, so no call leaves state for the next.
Each violation raises `RewardProgramError` naming the operation and the bound; the steering loop
turns it into `RewardError` and the controller falls back.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterator
from typing import Any

import torch
import torch.nn.functional as torch_f
from torch import Tensor

from vls.rewards import primitives
from vls.rewards.sandbox import (
    FUNCTIONAL,
    LINALG_FUNCTIONS,
    MATH_NAMES,
    SAFE_BUILTIN_NAMES,
    TORCH_BOUNDED,
    TORCH_CONSTANTS,
    TORCH_FUNCTIONS,
    RewardProgramError,
    check_source,
)
from vls.rewards.tensor_guard import LIMITS, METER, Guard, Limits, Meter, current_meter

__all__ = ["LIMITS", "Limits", "SandboxedFunction", "make_namespace"]


# -- the Python helpers the rewritten source calls ---------------------------------------------


def _length(x: Any) -> int | None:
    if isinstance(x, Tensor):
        if x.dim() == 0:
            raise RewardProgramError("iteration over a 0-d tensor")
        return int(x.shape[0])
    try:
        return len(x)
    except TypeError:
        return None


def _iterate(x: Any) -> Iterator[Any]:
    """`for a in x` / comprehensions: charged up front when x has a length, else per item."""
    m = current_meter()
    n = _length(x)
    if n is not None:
        m.iterate(n)
        return iter(x)
    return _counted(iter(x), m)


def _counted(it: Iterator[Any], m: Meter) -> Iterator[Any]:
    for item in it:
        m.iterate(1)
        yield item


_ARITH = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv,
          "//": operator.floordiv, "%": operator.mod, "**": operator.pow, "@": operator.matmul}
_SEQUENCES = (str, list, tuple)


def _int(v: Any) -> bool:
    return type(v) is int or type(v) is bool


def _arith(op: str, a: Any, b: Any) -> Any:
    """`a op b` with Python ints bounded and sequences never repeated or %-formatted."""
    if not (isinstance(a, Tensor) or isinstance(b, Tensor)):
        lim = current_meter().limits
        if isinstance(a, _SEQUENCES) or isinstance(b, _SEQUENCES):
            if op == "*":
                raise RewardProgramError("repeating a list, tuple or string with '*' is not "
                                         "allowed")
            if op == "%":
                raise RewardProgramError("string formatting with '%' is not allowed")
            if op == "+" and _length(a) is not None and _length(b) is not None \
                    and _length(a) + _length(b) > lim.sequence:
                raise RewardProgramError(f"a sequence longer than {lim.sequence} items")
        elif _int(a) and _int(b):
            bits = max(abs(a).bit_length(), abs(b).bit_length())
            if op == "**" and b > 0:
                bits = abs(a).bit_length() * b
            elif op == "*":
                bits = abs(a).bit_length() + abs(b).bit_length()
            if bits > lim.int_bits:
                raise RewardProgramError(f"a Python integer of more than {lim.int_bits} bits")
    return _ARITH[op](a, b)


def _no_tensor(name: str, fn: Callable) -> Callable:
    def call(x: Any, *rest: Any) -> Any:
        if isinstance(x, Tensor):
            raise RewardProgramError(f"{name}() of a tensor is not allowed (it would leave the "
                                     "batch and the gradient)")
        out = fn(x, *rest)
        if _int(out) and abs(out).bit_length() > current_meter().limits.int_bits:
            raise RewardProgramError(f"{name}() made an integer of more than "
                                     f"{current_meter().limits.int_bits} bits")
        return out

    return call


def _charging(fn: Callable, first_only: bool = True, materialise: bool = False) -> Callable:
    """A builtin that iterates its first argument (or all of them): charge their length first;
    `materialise` returns a list (zip, enumerate, reversed), so that a loop over it is charged
    once, by its length."""

    def call(*args: Any, **kwargs: Any) -> Any:
        m = current_meter()
        for a in args[:1] if first_only else args:
            n = _length(a)
            if n is not None:
                m.iterate(n)
        out = fn(*args, **kwargs)
        return list(out) if materialise else out

    return call


def _extreme(fn: Callable) -> Callable:
    """min / max: one iterable argument is iterated (charged); several are compared."""
    charged = _charging(fn)
    return lambda *args, **kwargs: charged(*args, **kwargs) if len(args) == 1 \
        else fn(*args, **kwargs)


def _bounded_range(*args: Any) -> range:
    if not all(_int(a) for a in args):
        raise RewardProgramError("range() takes Python integers (use int(...) on shapes)")
    r = range(*args)
    if len(r) > current_meter().limits.iterations:
        raise RewardProgramError(f"range() of {len(r)} items exceeds the iteration budget "
                                 f"({current_meter().limits.iterations})")
    return r


def _builtins() -> dict[str, Any]:
    import builtins as py

    safe = {n: getattr(py, n) for n in SAFE_BUILTIN_NAMES}
    safe |= {n: _charging(getattr(py, n)) for n in ("sum", "list", "tuple")}
    safe |= {n: _extreme(getattr(py, n)) for n in ("min", "max")}
    safe |= {"zip": _charging(zip, first_only=False, materialise=True),
             "enumerate": _charging(enumerate, materialise=True),
             "reversed": _charging(reversed, materialise=True)}
    safe |= {"int": _no_tensor("int", int), "float": _no_tensor("float", float),
             "round": _no_tensor("round", round), "range": _bounded_range,
             "print": lambda *a, **k: None}
    return safe


def _proxy(members: dict[str, Any]) -> Any:
    """A stand-in module that has only the allow-listed members."""
    import types

    return types.SimpleNamespace(**members)


def make_namespace() -> dict[str, Any]:
    """Fresh globals for one compiled reward: proxies, safe builtins, primitives, helpers."""
    functional = _proxy({n: getattr(torch_f, n) for n in FUNCTIONAL})
    members = {n: getattr(torch, n) for n in TORCH_FUNCTIONS | TORCH_BOUNDED | TORCH_CONSTANTS}
    members["linalg"] = _proxy({n: getattr(torch.linalg, n) for n in LINALG_FUNCTIONS})
    members["nn"] = _proxy({"functional": functional})
    safe = _builtins()
    ns: dict[str, Any] = {"__builtins__": safe, "torch": _proxy(members),
                          "math": _proxy({n: getattr(math, n) for n in MATH_NAMES}),
                          "F": functional, "__vls_iter": _iterate, "__vls_arith": _arith}
    return ns | safe | primitives.PRIMITIVES


class SandboxedFunction:
    """A checked `reward(traj, kp[, grip])`, run in its restricted namespace under `Limits`."""

    def __init__(self, source: str, limits: Limits = LIMITS) -> None:
        tree = check_source(source)
        self.source, self.limits = source, limits
        ns = make_namespace()
        try:
            exec(compile(tree, "<reward>", "exec"), ns)  # checked AST, restricted namespace
        except RewardProgramError:
            raise
        except Exception as e:
            raise RewardProgramError(f"defining the reward failed: {type(e).__name__}: {e}") from e
        self._fn = ns["reward"]
        self.takes_gripper = self._fn.__code__.co_argcount == 3

    def __call__(self, path: Tensor, kp: Tensor, grip: Tensor | None = None) -> Any:
        """path `[B, P, 3]` m, kp `[K, 3]` m, grip `[B, T]`: each reaches the program as a copy
        (the path's and the gripper's stay differentiable); returns what the program returns."""
        if self.takes_gripper and grip is None:
            raise RewardProgramError("this reward needs the gripper command (traj, kp, grip)")
        args = (path.clone(), kp.detach().clone()) + ((grip.clone(),) if self.takes_gripper
                                                      else ())
        meter = Meter(self.limits)
        token = METER.set(meter)
        try:
            with Guard(meter):
                return self._fn(*args)
        except RecursionError:
            raise RewardProgramError("the reward recursed too deeply") from None
        finally:
            METER.reset(token)
