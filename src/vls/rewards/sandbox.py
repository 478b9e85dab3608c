"""The sandbox for reward source: model-written code is untrusted input.

Two layers, both needed:

1. `check_source` reads the source as an AST before anything runs and admits only an allow-list:
   top-level `def` and constant assignments; inside functions assignments to names, `if`, `for`,
   `return`, `assert`; arithmetic, comparisons, calls, subscripts, comprehensions. Attribute
   access is limited to allow-listed torch / math functions and tensor methods (no name with a
   leading underscore or `__` anywhere, no in-place methods). No imports, `while`, `try`, `with`,
   `class`, `lambda`, `global`, f-strings, `del`, starred or keyword unpacking. `**` takes a small
   constant exponent. Every name read must be a parameter, a local, or one of the sandbox's
   globals. `x += y` is rewritten to `x = x + y`, so reward code never changes its inputs in place.
2. The code runs with a namespace of its own: `torch`, `math` and `F` are proxies exposing only
   the allow-listed functions, the builtins are a short safe list, `range` and tensor
   constructors are size-bounded, and one call may iterate at most `ITERATION_BUDGET` times.

Each rejection raises `RewardProgramError("line N: ... ")` naming the rule broken.
"""

from __future__ import annotations

import ast
import math
import types
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as torch_f

from vls.rewards import primitives


class RewardProgramError(ValueError):
    """Reward source or a program that is rejected; the message says which line and which rule."""


MAX_ELEMENTS = 1_000_000  # largest tensor a reward may construct
ITERATION_BUDGET = 100_000  # loop iterations per call, over all `range`s
MAX_EXPONENT = 16
MAX_SOURCE_CHARS = 20_000

TORCH_FUNCTIONS = frozenset("""
abs acos add amax amin argmax argmin as_tensor asin atan atan2 cat cdist clamp clamp_max clamp_min
clip cos cosh cross cummax cummin cumprod cumsum diff dist div dot einsum erf exp expm1 flip
full_like isfinite log log1p log2 logsumexp matmul max maximum mean median min minimum mul
nan_to_num neg norm ones_like pow prod relu sigmoid sign sin sinh softmax sort sqrt square stack std
sub sum tanh topk unbind var where zeros_like
""".split())
TORCH_BOUNDED = frozenset({"linspace", "arange", "zeros", "ones", "full", "tensor"})
TORCH_CONSTANTS = frozenset({"pi", "e", "inf", "float32", "float64"})
LINALG_FUNCTIONS = frozenset({"norm", "vector_norm"})
FUNCTIONAL = frozenset({"relu", "softplus", "sigmoid", "normalize", "cosine_similarity",
                        "smooth_l1_loss", "mse_loss", "l1_loss"})
MATH_NAMES = frozenset({"pi", "e", "inf", "sqrt", "exp", "log", "cos", "sin", "tan", "atan2",
                        "hypot", "radians", "degrees", "floor", "ceil"})
TENSOR_ATTRIBUTES = frozenset("""
T abs all amax amin any argmax argmin clamp clamp_max clamp_min clip cos cummax cummin cumprod
cumsum detach diff dim dot double exp expand expand_as flatten flip float indices log log1p matmul
max mean min neg norm numel permute pow prod relu reshape shape sigmoid sign sin size softmax sort
sqrt square squeeze std sum tanh topk transpose unbind unsqueeze values var view logsumexp ndim
""".split())
SAFE_BUILTIN_NAMES = ("abs", "min", "max", "len", "enumerate", "zip", "float", "sum", "round",
                      "reversed", "bool", "list", "tuple", "isinstance")
DENIED_NAMES = frozenset({"exec", "eval", "compile", "open", "getattr", "setattr", "delattr",
                          "globals", "locals", "vars", "__import__", "breakpoint", "input", "help",
                          "dir", "type", "object", "super", "memoryview", "exit", "quit", "id",
                          "classmethod", "staticmethod", "property", "bytearray", "bytes", "os",
                          "sys", "subprocess", "importlib", "builtins", "format", "chr", "ord"})

_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult)
_EXPRS = (ast.BoolOp, ast.BinOp, ast.UnaryOp, ast.Compare, ast.Call, ast.IfExp, ast.Constant,
          ast.Name, ast.Attribute, ast.Subscript, ast.Slice, ast.Tuple, ast.List, ast.ListComp,
          ast.GeneratorExp, ast.comprehension, ast.keyword, ast.arguments, ast.arg)
_CONTEXT = (ast.Load, ast.Store, ast.And, ast.Or, ast.Not, ast.USub, ast.UAdd, ast.Eq, ast.NotEq,
            ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.In, ast.NotIn, *_BINOPS)
_STRUCTURE = (ast.Module, ast.FunctionDef, ast.stmt, ast.expr_context, ast.operator, ast.boolop,
              ast.unaryop, ast.cmpop)
_IN_FUNCTION = (ast.Return, ast.Assign, ast.AugAssign, ast.If, ast.For, ast.Expr, ast.Pass,
                ast.Break, ast.Continue, ast.Assert)
_FORBIDDEN = {
    ast.Import: "imports are not allowed", ast.ImportFrom: "imports are not allowed",
    ast.While: "`while` loops are not allowed (use `for i in range(n)`)",
    ast.Try: "`try` is not allowed", ast.With: "`with` is not allowed",
    ast.ClassDef: "classes are not allowed", ast.Lambda: "`lambda` is not allowed",
    ast.Global: "`global` is not allowed", ast.Nonlocal: "`nonlocal` is not allowed",
    ast.Delete: "`del` is not allowed", ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed", ast.Starred: "`*` unpacking is not allowed",
    ast.Dict: "dict literals are not allowed", ast.DictComp: "dict literals are not allowed",
    ast.Set: "set literals are not allowed", ast.SetComp: "set literals are not allowed",
    ast.NamedExpr: "`:=` is not allowed", ast.Yield: "`yield` is not allowed",
    ast.YieldFrom: "`yield` is not allowed", ast.Await: "`await` is not allowed",
    ast.AsyncFunctionDef: "async functions are not allowed", ast.Raise: "`raise` is not allowed",
    ast.AnnAssign: "annotated assignments are not allowed",
}


def _fail(node: ast.AST | None, rule: str) -> RewardProgramError:
    line = getattr(node, "lineno", None)
    return RewardProgramError(f"line {line}: {rule}" if line else rule)


def _attribute_chain(node: ast.Attribute) -> list[str] | None:
    """`torch.linalg.norm` -> ['torch', 'linalg', 'norm']; None if the root is not a name."""
    parts = []
    cur: ast.AST = node
    while isinstance(cur, ast.Attribute):
        parts.append(cur.attr)
        cur = cur.value
    if not isinstance(cur, ast.Name):
        return None
    return [cur.id, *reversed(parts)]


def _check_attribute(node: ast.Attribute) -> None:
    if node.attr.startswith("_") or "__" in node.attr:
        raise _fail(node, f"attribute {node.attr!r} is not allowed (no underscore names)")
    chain = _attribute_chain(node)
    root = chain[0] if chain else None
    if root == "torch":
        top = TORCH_FUNCTIONS | TORCH_BOUNDED | TORCH_CONSTANTS | {"linalg", "nn"}
        ok = ((len(chain) == 2 and chain[1] in top)
              or (len(chain) == 3 and chain[1] == "linalg" and chain[2] in LINALG_FUNCTIONS)
              or (len(chain) == 3 and chain[1:] == ["nn", "functional"])
              or (len(chain) == 4 and chain[1:3] == ["nn", "functional"]
                  and chain[3] in FUNCTIONAL))
        if not ok:
            raise _fail(node, f"'{'.'.join(chain)}' is not an allowed torch function")
    elif root == "math":
        if len(chain) != 2 or chain[1] not in MATH_NAMES:
            raise _fail(node, f"'{'.'.join(chain)}' is not an allowed math name")
    elif root == "F":
        if len(chain) != 2 or chain[1] not in FUNCTIONAL:
            raise _fail(node, f"'{'.'.join(chain)}' is not an allowed torch.nn.functional name")
    else:  # tensor fields and methods, checked from the root outwards
        for attr in (chain[1:] if chain else [node.attr]):
            if attr not in TENSOR_ATTRIBUTES:
                raise _fail(node, f"attribute '.{attr}' is not an allowed tensor method or field")


def _small_constant(node: ast.AST) -> bool:
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        node = node.operand
    return (isinstance(node, ast.Constant) and isinstance(node.value, int | float)
            and not isinstance(node.value, bool) and abs(node.value) <= MAX_EXPONENT)


def _constant_expression(node: ast.AST) -> bool:
    if isinstance(node, ast.UnaryOp):
        return _constant_expression(node.operand)
    if isinstance(node, ast.Tuple | ast.List):
        return len(node.elts) <= 64 and all(_constant_expression(e) for e in node.elts)
    return isinstance(node, ast.Constant) and isinstance(node.value, int | float | str | bool)


def _is_sequence_literal(node: ast.AST) -> bool:
    return isinstance(node, ast.List | ast.Tuple | ast.ListComp) or (
        isinstance(node, ast.Constant) and isinstance(node.value, str | bytes))


class _AugAssignRewriter(ast.NodeTransformer):
    """`x op= y` -> `x = x op y`: no in-place change of a tensor the caller owns."""

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.Assign:
        if not isinstance(node.target, ast.Name):
            raise _fail(node, "only plain names can be updated with `op=`")
        load = ast.Name(id=node.target.id, ctx=ast.Load())
        new = ast.Assign(targets=[ast.Name(id=node.target.id, ctx=ast.Store())],
                         value=ast.BinOp(left=load, op=node.op, right=node.value))
        return ast.copy_location(new, node)


def _names_bound(fn: ast.FunctionDef) -> set[str]:
    bound = {a.arg for a in fn.args.args}
    for node in ast.walk(fn):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            bound.add(node.id)
    return bound


def check_source(source: str, available: set[str] | None = None) -> ast.Module:
    """Static check of reward source; returns the (rewritten) AST or raises RewardProgramError."""
    if not isinstance(source, str):
        raise RewardProgramError(f"reward source must be a string, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise RewardProgramError(f"reward source is too long ({len(source)} > {MAX_SOURCE_CHARS})")
    if "\x00" in source:
        raise RewardProgramError("reward source contains a NUL byte")
    try:
        tree = ast.parse(source, mode="exec")
    except SyntaxError as e:
        raise RewardProgramError(f"line {e.lineno}: syntax error: {e.msg}") from None
    available = set(namespace_names()) if available is None else available
    module_names: set[str] = set()
    functions: dict[str, ast.FunctionDef] = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.FunctionDef):
            functions[stmt.name] = stmt
            module_names.add(stmt.name)
        elif isinstance(stmt, ast.Assign) and all(isinstance(t, ast.Name) for t in stmt.targets):
            if not _constant_expression(stmt.value):
                raise _fail(stmt, "top-level assignments must be constants (NAME = 0.05)")
            module_names.update(t.id for t in stmt.targets)
        elif isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
            continue  # docstring
        elif type(stmt) in _FORBIDDEN:
            raise _fail(stmt, _FORBIDDEN[type(stmt)])
        else:
            raise _fail(stmt, f"{type(stmt).__name__} is not allowed at the top level "
                              "(only `def` and NAME = constant)")
    if "reward" not in functions:
        raise RewardProgramError("the source must define `def reward(traj, kp):`")
    nargs = len(functions["reward"].args.args)
    if nargs not in (2, 3):
        raise _fail(functions["reward"], "reward must take (traj, kp) or (traj, kp, grip)")

    nodes = sorted(ast.walk(tree), key=lambda n: (getattr(n, "lineno", 0),
                                                  getattr(n, "col_offset", 0)))
    for node in nodes:  # the most specific rules first, in source order
        if type(node) in _FORBIDDEN:
            raise _fail(node, _FORBIDDEN[type(node)])
        if isinstance(node, ast.Name) and ("__" in node.id or node.id in DENIED_NAMES):
            raise _fail(node, f"name {node.id!r} is not allowed")
    for node in nodes:
        if isinstance(node, ast.FunctionDef):
            if node not in tree.body:
                raise _fail(node, "nested functions are not allowed")
            if node.decorator_list:
                raise _fail(node, "decorators are not allowed")
            a = node.args
            if a.vararg or a.kwarg or a.kwonlyargs or a.posonlyargs:
                raise _fail(node, "only plain positional parameters are allowed")
            if any(not isinstance(d, ast.Constant) for d in a.defaults):
                raise _fail(node, "parameter defaults must be constants")
            for stmt in ast.walk(node):
                if isinstance(stmt, ast.FunctionDef) and stmt is not node:
                    raise _fail(stmt, "nested functions are not allowed")
                if isinstance(stmt, ast.stmt) and stmt is not node and not isinstance(
                        stmt, _IN_FUNCTION):
                    raise _fail(stmt, _FORBIDDEN.get(
                        type(stmt), f"{type(stmt).__name__} is not allowed in a function"))
        elif isinstance(node, ast.Attribute):
            _check_attribute(node)
        elif isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Pow) and not _small_constant(node.right):
                raise _fail(node, f"'**' needs a constant exponent of at most {MAX_EXPONENT} "
                                  "(e.g. d ** 2); use torch.pow for tensor exponents")
            if isinstance(node.op, ast.Mult) and (_is_sequence_literal(node.left)
                                                  or _is_sequence_literal(node.right)):
                raise _fail(node, "repeating a list or string with '*' is not allowed")
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                targets = t.elts if isinstance(t, ast.Tuple) else [t]
                if not all(isinstance(x, ast.Name) for x in targets):
                    raise _fail(node, "assign to plain names only (no `x[i] = ...` or `x.a = ...`)")
        elif isinstance(node, ast.For) and node.orelse:
            raise _fail(node, "`for ... else` is not allowed")
        elif isinstance(node, ast.Call) and any(k.arg is None for k in node.keywords):
            raise _fail(node, "`**` unpacking is not allowed")
        elif isinstance(node, ast.Constant) and isinstance(node.value, bytes):
            raise _fail(node, "bytes literals are not allowed")
        elif not isinstance(node, _STRUCTURE + _EXPRS + _CONTEXT):
            raise _fail(node, f"{type(node).__name__} is not allowed")

    for fn in functions.values():
        known = available | module_names | _names_bound(fn)
        for node in ast.walk(fn):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) \
                    and node.id not in known:
                raise _fail(node, f"name {node.id!r} is not defined or not available "
                                  "(the sandbox offers torch, math, F, the primitives and "
                                  "a few builtins)")
    return ast.fix_missing_locations(_AugAssignRewriter().visit(tree))


# -- the runtime namespace ----------------------------------------------------------------------


class _Budget:
    """Loop iterations left in the current call (reset by `SandboxedFunction.__call__`)."""

    def __init__(self) -> None:
        self.left = ITERATION_BUDGET

    def charge(self, n: int) -> None:
        self.left -= n
        if self.left < 0:
            raise RewardProgramError(f"the reward loops more than {ITERATION_BUDGET} times")


def _bounded_range(budget: _Budget) -> Callable[..., range]:
    def safe_range(*args: Any) -> range:
        if not all(isinstance(a, int) and not isinstance(a, bool) for a in args):
            raise RewardProgramError("range() takes Python integers (use int(...) on shapes)")
        r = range(*args)
        budget.charge(len(r))
        return r

    return safe_range


def _safe_int(x: Any) -> int:
    if isinstance(x, torch.Tensor):
        raise RewardProgramError("int() of a tensor is not allowed (it would leave the batch)")
    return int(x)


def _bounded_constructor(name: str) -> Callable[..., torch.Tensor]:
    fn = getattr(torch, name)

    def make(*args: Any, **kwargs: Any) -> torch.Tensor:
        if name in ("zeros", "ones", "full"):
            n_size = len(args) - (name == "full")  # full(size, fill_value)
            size = (args[0] if n_size == 1 else args[:n_size]) if args else kwargs.get("size", ())
            dims = size if isinstance(size, tuple | list | torch.Size) else (size,)
            count = math.prod(int(d) for d in dims) if dims else 1
        elif name == "linspace":
            count = int(args[2] if len(args) > 2 else kwargs.get("steps", 0))
        elif name == "arange":
            nums = [float(a) for a in args]
            start, end, step = (0.0, nums[0], 1.0) if len(nums) == 1 else (
                nums[0], nums[1], nums[2] if len(nums) > 2 else 1.0)
            count = math.ceil(abs((end - start) / step)) if step else MAX_ELEMENTS + 1
        else:
            count = 0
        if count > MAX_ELEMENTS:
            raise RewardProgramError(f"torch.{name} of {count} elements exceeds {MAX_ELEMENTS}")
        out = fn(*args, **kwargs)
        if out.numel() > MAX_ELEMENTS:
            raise RewardProgramError(f"torch.{name} made {out.numel()} elements")
        return out

    return make


def _proxy(members: dict[str, Any]) -> types.SimpleNamespace:
    """A stand-in module that has only the allow-listed members."""
    return types.SimpleNamespace(**members)


def namespace_names() -> list[str]:
    return ["torch", "math", "F", "range", "int", "print", *SAFE_BUILTIN_NAMES,
            *primitives.PRIMITIVES]


def make_namespace(budget: _Budget) -> dict[str, Any]:
    """Fresh globals for one compiled reward: proxies, safe builtins, primitives."""
    functional = _proxy({n: getattr(torch_f, n) for n in FUNCTIONAL})
    torch_members: dict[str, Any] = {n: getattr(torch, n) for n in TORCH_FUNCTIONS}
    torch_members |= {n: _bounded_constructor(n) for n in TORCH_BOUNDED}
    torch_members |= {n: getattr(torch, n) for n in TORCH_CONSTANTS}
    torch_members["linalg"] = _proxy(
        {n: getattr(torch.linalg, n) for n in LINALG_FUNCTIONS})
    torch_members["nn"] = _proxy({"functional": functional})
    builtins = {n: __builtins__[n] if isinstance(__builtins__, dict) else getattr(__builtins__, n)
                for n in SAFE_BUILTIN_NAMES}
    builtins |= {"range": _bounded_range(budget), "int": _safe_int, "print": lambda *a, **k: None}
    ns: dict[str, Any] = {"__builtins__": builtins, "torch": _proxy(torch_members),
                          "math": _proxy({n: getattr(math, n) for n in MATH_NAMES}),
                          "F": functional}
    ns |= builtins
    ns |= primitives.PRIMITIVES
    return ns


class SandboxedFunction:
    """A checked `reward(traj, kp[, grip])`, run in its restricted namespace."""

    def __init__(self, source: str) -> None:
        tree = check_source(source)
        self.source = source
        self._budget = _Budget()
        ns = make_namespace(self._budget)
        try:
            exec(compile(tree, "<reward>", "exec"), ns)  # checked AST, restricted namespace
        except RewardProgramError:
            raise
        except Exception as e:
            raise RewardProgramError(f"defining the reward failed: {type(e).__name__}: {e}") from e
        self._fn = ns["reward"]
        self.takes_gripper = self._fn.__code__.co_argcount == 3

    def __call__(self, path: torch.Tensor, kp: torch.Tensor,
                 grip: torch.Tensor | None = None) -> Any:
        self._budget.left = ITERATION_BUDGET
        if self.takes_gripper:
            if grip is None:
                raise RewardProgramError("this reward needs the gripper command (traj, kp, grip)")
            return self._fn(path, kp, grip)
        return self._fn(path, kp)
