"""Bounds on the tensor operations of one reward call, checked before each runs.

`Guard` is a `TorchFunctionMode`: while a reward program runs (the program and the primitives it
calls), every torch function, tensor method and operator reaches `Guard.__torch_function__`
before it dispatches. From the arguments' shapes it bounds the result (broadcasting,
concatenation, `expand`, factories with positional or keyword sizes, advanced indexing, and
contractions -- matmul, einsum, cdist -- whose shapes come from a dry run on the meta device and
whose multiply-adds count as work) and charges the call's `Meter`; past a bound, or for a write
(`out=`, `inplace=`, an in-place method), it raises `RewardProgramError` and the operation never
runs. `vls.rewards.runtime` explains the whole design; `Limits` holds the numbers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.overrides import TorchFunctionMode

from vls.rewards.sandbox import RewardProgramError
from vls.steering.deadline import current_deadline


@dataclass(frozen=True)
class Limits:
    """What one reward call may do (defaults fit B = 64 particles with ample room)."""

    max_elements: int = 1_000_000  # elements of any one tensor, views included
    call_elements: int = 20_000_000  # elements all operations of one call may produce
    call_work: int = 200_000_000  # element-operations of one call (a matmul: its multiply-adds)
    iterations: int = 100_000  # loop, comprehension and builtin iterations of one call
    int_bits: int = 64  # largest Python int
    sequence: int = 100_000  # longest list, tuple or string
    timeout_s: float = 2.0  # deadline of a call made outside a steering loop


LIMITS = Limits()

# -- the meter of the call in progress ---------------------------------------------------------


class Meter:
    """Counters of one call; the guard and the Python helpers charge it."""

    __slots__ = ("deadline", "elements", "iterations", "limits", "work")

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        outer = current_deadline()
        own = time.monotonic() + limits.timeout_s
        self.deadline = own if outer is None else min(own, outer)
        self.elements = self.work = self.iterations = 0

    def tick(self) -> None:
        if time.monotonic() > self.deadline:
            raise RewardProgramError("the reward passed its deadline (it takes too long)")

    def iterate(self, n: int) -> None:
        self.iterations += n
        if self.iterations > self.limits.iterations:
            raise RewardProgramError(
                f"the reward iterates more than {self.limits.iterations} times in one call")
        self.tick()

    def charge(self, name: str, elements: int, work: int) -> None:
        lim = self.limits
        if elements > lim.max_elements:
            raise RewardProgramError(f"'{name}' would make a tensor of {elements} elements "
                                     f"(at most {lim.max_elements})")
        self.elements += elements
        self.work += work
        if self.elements > lim.call_elements:
            raise RewardProgramError(f"the reward makes more than {lim.call_elements} tensor "
                                     f"elements in one call (at '{name}')")
        if self.work > lim.call_work:
            raise RewardProgramError(f"the reward does more than {lim.call_work} element "
                                     f"operations in one call (at '{name}')")


METER: ContextVar[Meter | None] = ContextVar("vls_reward_meter", default=None)


def current_meter() -> Meter:
    m = METER.get()
    if m is None:  # a helper used outside a call (never by the sandbox itself)
        raise RewardProgramError("a sandboxed helper ran outside a reward call")
    return m


# -- bounds of tensor operations, from their arguments ----------------------------------------

_FREE = frozenset({"__get__", "dim", "size", "numel", "__len__", "__bool__", "__float__",
                   "__int__", "__index__", "is_floating_point", "__format__", "__repr__"})
_WRITES = frozenset({"__setitem__", "__iadd__", "__isub__", "__imul__", "__itruediv__",
                     "__ifloordiv__", "__imod__", "__ipow__", "__imatmul__", "__iand__",
                     "__ior__", "__ixor__", "__ilshift__", "__irshift__", "retain_grad",
                     "register_hook", "backward", "share_memory_"})
_CONTRACTIONS = frozenset({"matmul", "__matmul__", "__rmatmul__", "mm", "bmm", "mv", "dot",
                           "vdot", "inner", "outer", "einsum", "cdist"})
_FACTORIES = frozenset({"zeros", "ones", "full", "arange", "linspace", "tensor", "as_tensor"})


def _tensors(args: Iterable[Any]) -> Iterator[Tensor]:
    for a in args:
        if isinstance(a, Tensor):
            yield a
        elif isinstance(a, list | tuple):
            for b in a:
                if isinstance(b, Tensor):
                    yield b


def _broadcast_numel(shapes: list[torch.Size]) -> int:
    """Elements of the broadcast of `shapes`, 0 when they do not broadcast (cat, stack)."""
    n = 1
    for i in range(1, max(len(s) for s in shapes) + 1):
        d = 1
        for s in shapes:
            if len(s) >= i and s[-i] != 1:
                if d == 1:
                    d = s[-i]
                elif s[-i] != d:
                    return 0
        n *= d
    return n


def _meta(x: Any) -> Any:
    if isinstance(x, Tensor):
        return torch.empty(x.shape, dtype=x.dtype, device="meta")
    if isinstance(x, list | tuple):
        return type(x)(_meta(y) for y in x)
    return x


def _dry_run(name: str, func: Callable, args: tuple, kwargs: dict) -> int:
    """Elements of func's result, from a shape-only run on the meta device."""
    try:
        out = func(*_meta(args), **{k: _meta(v) for k, v in kwargs.items()})
    except Exception as e:
        raise RewardProgramError(f"'{name}': {type(e).__name__}: {str(e)[:200]}") from None
    return sum(t.numel() for t in _tensors([out]))


def _einsum_work(args: tuple, out_numel: int) -> int:
    """Multiply-adds of an einsum: the output's elements times the contracted index sizes."""
    eq, ops = args[0], args[1:]
    if len(ops) == 1 and isinstance(ops[0], list | tuple):
        ops = tuple(ops[0])
    if not isinstance(eq, str):
        raise RewardProgramError("torch.einsum takes the equation first")
    eq = eq.replace(" ", "")
    lhs, _, rhs = eq.partition("->")
    sizes: dict[str, int] = {}
    for term, op in zip(lhs.split(","), ops, strict=False):
        if not isinstance(op, Tensor):
            continue
        head, ell, tail = term.partition("...")
        dims = list(op.shape)
        for c, d in zip(head, dims, strict=False):
            sizes[c] = max(sizes.get(c, 1), d)
        for c, d in zip(reversed(tail if ell else ""), reversed(dims), strict=False):
            sizes[c] = max(sizes.get(c, 1), d)
    kept = set(rhs) if "->" in eq else {c for c in sizes if lhs.count(c) == 1}
    return out_numel * math.prod(d for c, d in sizes.items() if c not in kept)


def _contraction(name: str, func: Callable, args: tuple, kwargs: dict) -> tuple[int, int]:
    out = _dry_run(name, func, args, kwargs)
    if name == "einsum":
        return out, _einsum_work(args, out)
    first = next(_tensors(args), None)
    k = first.shape[-1] if first is not None and first.dim() else 1
    return out, out * max(1, int(k))


def _size_args(args: tuple) -> tuple:
    return tuple(args[0]) if len(args) == 1 and isinstance(args[0], list | tuple | torch.Size) \
        else tuple(args)


def _scalar(v: Any) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise RewardProgramError("a tensor size or range bound must be finite")
    return f


def _factory_numel(name: str, args: tuple, kwargs: dict, cap: int) -> int:
    if name in ("zeros", "ones", "full"):
        size = kwargs.get("size")
        if size is None:
            size = _size_args(args[:1] if name == "full" else args)
        dims = size if isinstance(size, list | tuple | torch.Size) else (size,)
        return math.prod(max(0, int(_scalar(d))) for d in dims)
    if name == "linspace":
        steps = args[2] if len(args) > 2 else kwargs.get("steps", 0)
        return max(0, int(_scalar(steps)))
    if name == "arange":
        nums = [_scalar(a) for a in args]
        start, end, step = 0.0, None, 1.0
        if len(nums) == 1:
            end = nums[0]
        elif len(nums) >= 2:
            start, end = nums[0], nums[1]
            step = nums[2] if len(nums) > 2 else step
        start = _scalar(kwargs.get("start", start))
        end = _scalar(kwargs.get("end", end if end is not None else 0.0))
        step = _scalar(kwargs.get("step", step))
        return cap + 1 if step == 0 else max(0, math.ceil((end - start) / step))
    # tensor / as_tensor: count the scalars of (nested) Python data, iteratively
    data = args[0] if args else kwargs.get("data")
    if isinstance(data, Tensor):
        return data.numel()
    count, stack = 0, [data]
    while stack and count <= cap:
        x = stack.pop()
        if isinstance(x, list | tuple):
            stack.extend(x)
        else:
            count += x.numel() if isinstance(x, Tensor) else 1
    return count


def _advanced_index(index: Any) -> bool:
    items = index if isinstance(index, tuple) else (index,)
    return any(isinstance(i, Tensor | list) for i in items)


def _getitem_numel(func: Callable, args: tuple) -> int:
    base, index = args[0], args[1]
    items = index if isinstance(index, tuple) else (index,)
    masks = [i for i in items if isinstance(i, Tensor) and i.dtype == torch.bool]
    if masks:  # data-dependent: at most every element, times the other index tensors
        others = [i.numel() for i in items if isinstance(i, Tensor) and i.dtype != torch.bool]
        return base.numel() * math.prod(others)
    return _dry_run("indexing", func, args, {})


def _bound(name: str, func: Callable, args: tuple, kwargs: dict, meter: Meter) -> None:
    """Charge the call's meter for one operation before it runs (raises past a bound)."""
    tensors = list(_tensors(args)) + list(_tensors(kwargs.values()))
    given = sum(t.numel() for t in tensors)
    cap = meter.limits.max_elements
    if name in _CONTRACTIONS:
        out, work = _contraction(name, func, args, kwargs)
    elif name in _FACTORIES and not tensors:
        out = _factory_numel(name, args, kwargs, cap)
        work = out
    elif name == "expand":
        sizes, base = _size_args(args[1:]), args[0]
        lead = len(sizes) - base.dim()
        out = math.prod(int(base.shape[i - lead]) if int(s) == -1 else max(0, int(s))
                        for i, s in enumerate(sizes))
        work = 0
    elif name == "__getitem__" and _advanced_index(args[1]):
        out = _getitem_numel(func, args)
        work = out
    else:  # elementwise, reductions, concatenation, views: at most the broadcast or the sum
        out = given
        if len(tensors) > 1:
            out = max(out, _broadcast_numel([t.shape for t in tensors]))
        work = out + given
        if name == "unbind" and tensors:  # one Python object per slice
            d = kwargs.get("dim", args[1] if len(args) > 1 else 0)
            meter.iterate(int(tensors[0].shape[d]) if tensors[0].dim() else 0)
    meter.charge(name, int(out), int(work))


def _refuse_writes(name: str, kwargs: dict) -> None:
    if (kwargs.get("out") is not None or kwargs.get("inplace") or name in _WRITES
            or (name.endswith("_") and not name.endswith("__"))):
        raise RewardProgramError(f"'{name}' would write into a tensor (in-place or out=): "
                                 "reward code never changes a tensor")


class Guard(TorchFunctionMode):
    """Sees every tensor operation of one reward call before it runs; bounds it or refuses."""

    def __init__(self, meter: Meter) -> None:
        super().__init__()
        self.meter = meter

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = getattr(func, "__name__", "")
        if name in _FREE:
            return func(*args, **kwargs)
        m = self.meter
        m.tick()
        _refuse_writes(name, kwargs)
        _bound(name, func, args, kwargs, m)
        out = func(*args, **kwargs)
        if isinstance(out, Tensor) and out.numel() > m.limits.max_elements:
            raise RewardProgramError(f"'{name}' made a tensor of {out.numel()} elements")
        return out
