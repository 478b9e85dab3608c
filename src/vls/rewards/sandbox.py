"""The static checker for reward source: model-written code is untrusted input.

Two layers, both needed; this module is the first, `vls.rewards.runtime` the second.

1. `check_source` reads the source as an AST before anything runs and admits only an allow-list:
   top-level `def` and constant assignments; inside functions assignments to names, `if`, `for`,
   `return`, `assert`; arithmetic, comparisons, calls, subscripts, comprehensions. Attribute
   access is limited to allow-listed torch / math functions and tensor methods (no name with a
   leading underscore or `__` anywhere, no in-place methods); keywords are limited per function
   (never `out=` or `inplace=`). No imports, `while`, `try`, `with`, `match`, `class`, `lambda`,
   `global`, f-strings, `del`, annotations, starred or keyword unpacking, `%`-formatting of a
   string, repetition of a literal sequence. `**` takes a small constant exponent. Every name read
   must be a parameter, a local, or one of the sandbox's globals; functions are only called (never
   passed or stored) and never recursively (the call graph has no cycle). The nesting depth is
   checked first, so no later step can overflow a stack.
2. The checked tree is rewritten for the runtime: `x += y` becomes `x = x + y` (reward code never
   changes its inputs in place), every binary operator a call of `__vls_arith`, every loop and
   comprehension iterates through `__vls_iter`, and top-level lists become tuples (no state
   survives a call). `vls.rewards.runtime` defines those helpers and bounds each call.

Each rejection raises `RewardProgramError("line N: ... ")` naming the rule broken; parsing,
rewriting and checking raise nothing else.
"""

from __future__ import annotations

import ast
import inspect
import io
import tokenize

from vls.rewards import primitives


class RewardProgramError(ValueError):
    """Reward source or a program that is rejected; the message says which line and which rule."""


MAX_EXPONENT = 16
MAX_SOURCE_CHARS = 20_000
MAX_DEPTH = 60  # AST nesting; model-written rewards nest about 15-25 deep
MAX_LINE_OPERATORS = 150  # operators and brackets in one logical line (a bound on its depth)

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


# Keywords each callee takes (torch functions and tensor methods by name, builtins); none else.
# Never `out=` (a write into a tensor the caller owns) nor `inplace=`. Primitives and the
# program's own functions take their parameters' names.
_DIM = frozenset({"dim", "keepdim", "dtype"})
_KW = {
    **dict.fromkeys("sum mean prod amax amin argmax argmin max min median all any logsumexp"
                    .split(), _DIM),
    **dict.fromkeys(("std", "var"), _DIM | {"unbiased", "correction"}),
    **dict.fromkeys(("norm", "vector_norm"), _DIM | {"p", "ord"}),
    **dict.fromkeys("cumsum cumprod cummax cummin softmax".split(), frozenset({"dim", "dtype"})),
    **dict.fromkeys(("clamp", "clip"), frozenset({"min", "max"})),
    "clamp_min": {"min"}, "clamp_max": {"max"}, "topk": {"k", "dim", "largest", "sorted"},
    "sort": {"dim", "descending", "stable"}, "diff": {"n", "dim", "prepend", "append"},
    "cat": {"dim"}, "stack": {"dim"}, "unbind": {"dim"}, "cross": {"dim"}, "flip": {"dims"},
    "dist": {"p"}, "cdist": {"p"}, "pow": {"exponent"}, "add": {"alpha"}, "sub": {"alpha"},
    "div": {"rounding_mode"}, "nan_to_num": {"nan", "posinf", "neginf"},
    "linspace": {"start", "end", "steps", "dtype"}, "arange": {"start", "end", "step", "dtype"},
    "zeros": {"size", "dtype"}, "ones": {"size", "dtype"}, "full": {"size", "fill_value", "dtype"},
    "tensor": {"dtype"}, "as_tensor": {"dtype"}, "full_like": {"fill_value", "dtype"},
    "zeros_like": {"dtype"}, "ones_like": {"dtype"}, "flatten": {"start_dim", "end_dim"},
    "transpose": {"dim0", "dim1"}, "squeeze": {"dim"}, "unsqueeze": {"dim"}, "permute": {"dims"},
    "softplus": {"beta", "threshold"}, "normalize": {"p", "dim", "eps"},
    "cosine_similarity": {"dim", "eps"}, "smooth_l1_loss": {"reduction", "beta"},
    "mse_loss": {"reduction"}, "l1_loss": {"reduction"},
}
KEYWORDS: dict[str, frozenset[str]] = {k: frozenset(v) for k, v in _KW.items()}
BUILTIN_KEYWORDS = {"enumerate": frozenset({"start"}), "sum": frozenset({"start"})}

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
    ast.Match: "`match` is not allowed",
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


class _Rewriter(ast.NodeTransformer):
    """The checked tree as the runtime runs it (see the module docstring, layer 2)."""

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.Assign:
        if not isinstance(node.target, ast.Name):
            raise _fail(node, "only plain names can be updated with `op=`")
        load = ast.Name(id=node.target.id, ctx=ast.Load())
        new = ast.Assign(targets=[ast.Name(id=node.target.id, ctx=ast.Store())],
                         value=ast.BinOp(left=load, op=node.op, right=node.value))
        return self.visit(ast.copy_location(new, node))

    def visit_BinOp(self, node: ast.BinOp) -> ast.Call:
        self.generic_visit(node)
        call = ast.Call(func=ast.Name(id="__vls_arith", ctx=ast.Load()),
                        args=[ast.Constant(_SYMBOL[type(node.op)]), node.left, node.right],
                        keywords=[])
        return ast.copy_location(call, node)

    def _iterate(self, node: ast.For | ast.comprehension) -> None:
        node.iter = ast.copy_location(ast.Call(func=ast.Name(id="__vls_iter", ctx=ast.Load()),
                                               args=[node.iter], keywords=[]), node.iter)

    def visit_For(self, node: ast.For) -> ast.For:
        self.generic_visit(node)
        self._iterate(node)
        return node

    def visit_comprehension(self, node: ast.comprehension) -> ast.comprehension:
        self.generic_visit(node)
        self._iterate(node)
        return node


_SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.FloorDiv: "//",
           ast.Mod: "%", ast.Pow: "**", ast.MatMult: "@"}


def _names_bound(fn: ast.FunctionDef) -> set[str]:
    bound = {a.arg for a in fn.args.args}
    for node in ast.walk(fn):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            bound.add(node.id)
    return bound


def _scan_lines(source: str) -> None:
    """Before parsing: no logical line holds more than MAX_LINE_OPERATORS operators and brackets
    (thousands of `-` or `1 +` make the parser or the compiler overflow its stack)."""
    count, line = 0, 1
    try:
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type in (tokenize.NEWLINE, tokenize.ENDMARKER):
                count = 0
            elif tok.type == tokenize.OP and tok.string not in ",:;=":
                if count == 0:
                    line = tok.start[0]
                count += 1
                if count > MAX_LINE_OPERATORS:
                    raise RewardProgramError(
                        f"line {line}: a statement nests or chains too deeply (more than "
                        f"{MAX_LINE_OPERATORS} operators and brackets); split it")
    except (tokenize.TokenError, SyntaxError, IndentationError):
        return  # the parser reports it, with its line


def _check_depth(tree: ast.AST) -> None:
    """Iteratively (no recursion): no node deeper than MAX_DEPTH; gives missing lines too."""
    stack = [(tree, 0, 0)]
    while stack:
        node, depth, line = stack.pop()
        if hasattr(node, "lineno"):
            line = node.lineno
        elif isinstance(node, ast.stmt | ast.expr | ast.match_case | ast.comprehension
                        | ast.arguments):
            node.lineno = line  # match_case, comprehension and arguments have none of their own
        if depth > MAX_DEPTH:
            raise RewardProgramError(f"line {line}: the code nests more than {MAX_DEPTH} levels "
                                     "deep; split the expression")
        stack.extend((c, depth + 1, line) for c in ast.iter_child_nodes(node))


def _callee(node: ast.Call) -> tuple[str, str] | None:
    """(kind, name) of a call's target: ("torch", fn) for torch / F / math / tensor methods,
    ("name", fn) for a plain name; None for anything else (a call of a call's result, ...)."""
    if isinstance(node.func, ast.Attribute):
        return "torch", node.func.attr
    if isinstance(node.func, ast.Name):
        return "name", node.func.id
    return None


def _check_keywords(node: ast.Call, functions: dict[str, ast.FunctionDef]) -> None:
    given = [k.arg for k in node.keywords]
    if not given:
        return
    callee = _callee(node)
    if callee is None:
        raise _fail(node, "keyword arguments are allowed only on calls of named functions")
    kind, name = callee
    if kind == "torch":
        allowed = KEYWORDS.get(name, frozenset())
    elif name in functions:
        allowed = frozenset(a.arg for a in functions[name].args.args)
    elif name in primitives.PRIMITIVES:
        allowed = frozenset(inspect.signature(primitives.PRIMITIVES[name]).parameters)
    else:
        allowed = BUILTIN_KEYWORDS.get(name, frozenset())
    for k in given:
        if k not in allowed:
            extra = " (writing into a tensor is not allowed)" if k in ("out", "inplace") else ""
            raise _fail(node, f"keyword '{k}=' is not allowed for '{name}'{extra}; allowed: "
                              f"{sorted(allowed) or 'none'}")


def _check_calls(tree: ast.Module, functions: dict[str, ast.FunctionDef]) -> None:
    """The program's functions are only called, and the call graph has no cycle."""
    targets = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    graph: dict[str, set[str]] = {name: set() for name in functions}
    for name, fn in functions.items():
        local = _names_bound(fn)
        for node in ast.walk(fn):
            if isinstance(node, ast.Name) and node.id in functions and node.id not in local:
                if id(node) not in targets:
                    raise _fail(node, f"function '{node.id}' can only be called, not passed or "
                                      "stored")
                graph[name].add(node.id)
    state: dict[str, int] = {}  # 1 = on the path, 2 = done
    for root in graph:
        stack = [(root, iter(sorted(graph[root])))]
        state[root] = state.get(root, 0) or 1
        if state[root] == 2:
            continue
        while stack:
            name, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[name] = 2
                stack.pop()
            elif state.get(child) == 1:
                raise _fail(functions[child], f"function '{child}' calls itself (through "
                                              f"'{name}'): recursion is not allowed")
            elif state.get(child) is None:
                state[child] = 1
                stack.append((child, iter(sorted(graph[child]))))


def check_source(source: str, available: set[str] | None = None) -> ast.Module:
    """Static check of reward source; returns the rewritten AST or raises RewardProgramError
    (and nothing else: a tree too complex to handle is a RewardProgramError too)."""
    if not isinstance(source, str):
        raise RewardProgramError(f"reward source must be a string, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise RewardProgramError(f"reward source is too long ({len(source)} > {MAX_SOURCE_CHARS})")
    if "\x00" in source:
        raise RewardProgramError("reward source contains a NUL byte")
    try:
        _scan_lines(source)
        tree = ast.parse(source, mode="exec")
        _check_depth(tree)
        _check_tree(tree, set(namespace_names()) if available is None else available)
        for stmt in tree.body:  # module-level values are constants: lists become tuples
            if isinstance(stmt, ast.Assign):
                stmt.value = _as_tuples(stmt.value)
        return ast.fix_missing_locations(_Rewriter().visit(tree))
    except SyntaxError as e:
        raise RewardProgramError(f"line {e.lineno}: syntax error: {e.msg}") from None
    except (RecursionError, MemoryError):
        raise RewardProgramError("the source is too complex to check (it nests too deeply)"
                                 ) from None


def _as_tuples(node: ast.expr) -> ast.expr:
    if isinstance(node, ast.List | ast.Tuple):
        return ast.copy_location(ast.Tuple(elts=[_as_tuples(e) for e in node.elts],
                                           ctx=ast.Load()), node)
    return node


def _check_tree(tree: ast.Module, available: set[str]) -> None:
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
            if node.returns is not None or any(x.annotation is not None for x in a.args):
                raise _fail(node, "annotations are not allowed")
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
            if isinstance(node.op, ast.Mod) and isinstance(node.left, ast.Constant) \
                    and isinstance(node.left.value, str):
                raise _fail(node, "string formatting with '%' is not allowed")
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                targets = t.elts if isinstance(t, ast.Tuple) else [t]
                if not all(isinstance(x, ast.Name) for x in targets):
                    raise _fail(node, "assign to plain names only (no `x[i] = ...` or `x.a = ...`)")
        elif isinstance(node, ast.For) and node.orelse:
            raise _fail(node, "`for ... else` is not allowed")
        elif isinstance(node, ast.Call):
            if any(k.arg is None for k in node.keywords):
                raise _fail(node, "`**` unpacking is not allowed")
            _check_keywords(node, functions)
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
    _check_calls(tree, functions)


# -- names the runtime offers (vls.rewards.runtime builds them) -----------------------------


def namespace_names() -> list[str]:
    return ["torch", "math", "F", "range", "int", "print", *SAFE_BUILTIN_NAMES,
            *primitives.PRIMITIVES]
