"""Safe parsing of a plant's right-hand side ẍ = f(x, v, u; θ), and its exact partials.

The text is parsed by Python's ``ast`` and walked against a whitelist; nothing
is ever evaluated as Python.  What is allowed:

* numbers (integers and decimals, e.g. ``3``, ``0.5``, ``1e-3``) and the constant ``pi``;
* the names ``x`` (position), ``v`` (velocity), ``u`` (input) and the plant's
  declared parameters;
* ``+ - * / **``, unary ``-`` and ``+``, parentheses;
* the functions of :data:`FUNCTIONS`: ``sin cos tan asin acos atan sinh cosh tanh
  exp log sqrt abs sign`` (one argument) and ``atan2 min max`` (two arguments).

Everything else (attribute access, subscripts, strings, comparisons, boolean
operators, conditional expressions, lambdas, keyword or starred arguments,
other calls or names, ``%``, ``//``, ``^``) is refused with a ``ValueError``
whose message starts with ``f:``, names the offending token and lists the
allowed set.

The result is an :class:`ExpressionTree`: a small immutable tree of tuples
(see :func:`parse_expression`) with its canonical text (``ast.unparse`` of the
source: the same expression written with other spacing or redundant
parentheses has the same canonical text).  Constant sub-expressions are folded
to one float, in float arithmetic, as Python would compute them.

:func:`evaluate_partials` evaluates f and its nine first and second partials at
one point with second-order forward differentiation over the tree (no SymPy,
no compilation): this is how a plant is checked at a scenario's start, and an
independent reference for the generated kernel.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fptmpc.engine.fields import ConfigError

__all__ = [
    "FUNCTIONS",
    "VARIABLES",
    "CONSTANTS",
    "RESERVED",
    "MAX_LENGTH",
    "MAX_DEPTH",
    "MAX_DERIVATIVE_SIZE",
    "PARTIAL_NAMES",
    "ExpressionTree",
    "parse_expression",
    "evaluate_partials",
    "allowed_text",
    "tree_depth",
    "tree_size",
    "derivative_size",
    "check_derivative_size",
]

#: allowed functions -> number of arguments
FUNCTIONS: dict[str, int] = {
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1,
    "sinh": 1, "cosh": 1, "tanh": 1, "exp": 1, "log": 1, "sqrt": 1,
    "abs": 1, "sign": 1, "atan2": 2, "min": 2, "max": 2,
}
#: the state and input of ẍ = f(x, v, u)
VARIABLES = ("x", "v", "u")
#: named constants
CONSTANTS: dict[str, float] = {"pi": math.pi}
#: names a parameter may not take
RESERVED = frozenset(VARIABLES) | frozenset(FUNCTIONS) | frozenset(CONSTANTS)
#: the value and nine partials, in the order of a plant's ``derivs`` tuple
PARTIAL_NAMES = ("f", "f_x", "f_v", "f_u", "f_xx", "f_xv", "f_xu", "f_vv", "f_vu", "f_uu")
#: longest accepted expression text, characters
MAX_LENGTH = 4000
#: largest constant exponent |c| of a ** c (SymPy's work on (x + v)**c grows with c)
MAX_EXPONENT = 1000
#: deepest accepted nesting: every operator and function call inside another counts one
#: level (a sum of n terms written in one chain has n - 1).  The generated kernel writes f
#: fully parenthesised (Python's parser stops at 200 nested parentheses) and SymPy recurses
#: a few frames per level (a sin nested 150 deep exhausts Python's recursion limit)
MAX_DEPTH = 100
#: largest accepted estimate of the first and second derivatives' size (tree nodes, see
#: :func:`derivative_size`): SymPy's time grows faster than this size, about 15 s at the
#: limit on the development machine (a product of 250 factors would be ~10^8 and hours)
MAX_DERIVATIVE_SIZE = 50_000

_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_REFUSED_OPS = {ast.Mod: "%", ast.FloorDiv: "//", ast.BitXor: "^", ast.BitAnd: "&",
                ast.BitOr: "|", ast.LShift: "<<", ast.RShift: ">>", ast.MatMult: "@"}
_CONSTRUCTS = {
    ast.Attribute: "attribute access", ast.Subscript: "a subscript", ast.Compare: "a comparison",
    ast.BoolOp: "a boolean operator", ast.IfExp: "a conditional expression",
    ast.Lambda: "a lambda", ast.Starred: "a starred argument", ast.Dict: "a dict",
    ast.List: "a list", ast.Tuple: "a tuple", ast.Set: "a set", ast.ListComp: "a comprehension",
    ast.SetComp: "a comprehension", ast.DictComp: "a comprehension",
    ast.GeneratorExp: "a comprehension", ast.JoinedStr: "a string", ast.NamedExpr: "an "
    "assignment", ast.Await: "await", ast.Yield: "yield", ast.YieldFrom: "yield",
    ast.Slice: "a slice", ast.FormattedValue: "a string",
}


def allowed_text(params: tuple[str, ...] | list[str] = ()) -> str:
    """One line listing what an expression may contain."""
    names = ", ".join(VARIABLES + tuple(CONSTANTS))
    declared = f", the parameters ({', '.join(params)})" if params else \
        ", the declared parameters"
    fns = ", ".join(f"{n}({'a, b' if k == 2 else 'a'})" for n, k in FUNCTIONS.items())
    return f"allowed: numbers, {names}{declared}, + - * / ** and the functions {fns}"


@dataclass(frozen=True)
class ExpressionTree:
    """A validated expression.

    ``tree`` nodes are tuples: ``("n", value)`` number, ``("var", name)`` one of x, v, u,
    ``("par", name)`` a parameter, ``("neg", a)``, ``(op, a, b)`` with op in + - * / **,
    ``("fn", name, (args...))``.  ``params``: the parameter names it uses (sorted);
    ``variables``: which of x, v, u it uses.
    """

    text: str
    canonical: str
    tree: tuple
    params: tuple[str, ...]
    variables: frozenset[str]


def _fail(problem: str) -> ConfigError:
    return ConfigError("f", f"{problem}; {allowed_text()}")


def _segment(text: str, node: ast.AST) -> str:
    seg = ast.get_source_segment(text, node)
    return seg if seg is not None else ast.unparse(node)


@lru_cache(maxsize=4096)
def parse_expression(text: str) -> ExpressionTree:
    """Parse and validate ``text`` (cached per text); ValueError starting with ``f:``."""
    if not isinstance(text, str):
        raise ConfigError("f", f"expected a string, got {text!r}")
    if not text.strip():
        raise ConfigError("f", "expression plants need f, the right-hand side of "
                         "ẍ = f(x, v, u; params), e.g. \"(-k*x - b*v + u)/m\"")
    if len(text) > MAX_LENGTH:
        raise ConfigError("f", f"the expression has {len(text)} characters; at most {MAX_LENGTH}")
    try:
        module = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        col = f" at column {exc.offset}" if exc.offset else ""
        raise _fail(f"not a valid expression{col} ({exc.msg}): {text!r}") from None
    except (RecursionError, MemoryError):
        raise _fail("the expression is nested too deeply for the parser (about 1000 "
                    "operations in one chain, e.g. a sum of 1000 terms); split it with "
                    "parentheses or fewer terms") from None
    src = text.strip()
    params: set[str] = set()
    variables: set[str] = set()
    try:
        tree = _build(module.body, src, params, variables)
    except RecursionError:
        raise _fail("the expression is nested too deeply for the parser (about 1000 "
                    "operations in one chain, e.g. a sum of 1000 terms); split it with "
                    "parentheses or fewer terms") from None
    depth = tree_depth(tree)
    if depth > MAX_DEPTH:
        raise ConfigError("f", f"the expression ({tree_size(tree)} nodes) is nested {depth} "
                          f"levels deep; at most {MAX_DEPTH} (every operator or function call "
                          f"inside another counts one, a sum of n terms in one chain n - 1): "
                          f"group long sums with parentheses, e.g. (a + b + c) + (d + e + f), "
                          f"multiply out long products, or nest fewer functions and fractions")
    return ExpressionTree(text=text, canonical=ast.unparse(module.body), tree=tree,
                          params=tuple(sorted(params)), variables=frozenset(variables))


def _children(node: tuple) -> tuple:
    tag = node[0]
    if tag in ("n", "var", "par"):
        return ()
    if tag == "neg":
        return (node[1],)
    if tag == "fn":
        return node[2]
    return (node[1], node[2])


def tree_depth(tree: tuple) -> int:
    """Levels of nesting of a tree (a number or name is 0, ``x + u`` 1); iterative, so any
    tree the parser built can be measured."""
    deepest, stack = 0, [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        kids = _children(node)
        if kids:
            stack.extend((k, depth + 1) for k in kids)
        elif depth > deepest:
            deepest = depth
    return deepest


def tree_size(tree: tuple) -> int:
    """Nodes of a tree (numbers, names, operators and calls each count one)."""
    count, stack = 0, [tree]
    while stack:
        node = stack.pop()
        count += 1
        stack.extend(_children(node))
    return count


def _build(node: ast.AST, src: str, params: set[str], variables: set[str]) -> tuple:
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            what = "a string" if isinstance(value, (str, bytes)) else f"the constant {value!r}"
            raise _fail(f"{what} ({_segment(src, node)}) is not allowed")
        v = float(value) if abs(value) < 1e308 or isinstance(value, float) else math.inf
        if not math.isfinite(v):
            raise _fail(f"the number {_segment(src, node)} is not finite")
        return ("n", v)
    if isinstance(node, ast.Name):
        name = node.id
        if name in VARIABLES:
            variables.add(name)
            return ("var", name)
        if name in CONSTANTS:
            return ("n", CONSTANTS[name])
        if name in FUNCTIONS:
            raise _fail(f"{name!r} is a function; call it as {name}(...)")
        params.add(name)
        return ("par", name)
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.UAdd):
            return _build(node.operand, src, params, variables)
        if isinstance(node.op, ast.USub):
            a = _build(node.operand, src, params, variables)
            return _fold(("neg", a), src, node)
        op = "not" if isinstance(node.op, ast.Not) else "~"
        raise _fail(f"the operator {op!r} ({_segment(src, node)}) is not allowed")
    if isinstance(node, ast.BinOp):
        op = _BINARY.get(type(node.op))
        if op is None:
            sym = _REFUSED_OPS.get(type(node.op), type(node.op).__name__)
            hint = " (use ** for powers)" if sym == "^" else ""
            raise _fail(f"the operator {sym!r} ({_segment(src, node)}) is not allowed{hint}")
        a = _build(node.left, src, params, variables)
        b = _build(node.right, src, params, variables)
        if op == "**" and _is_number(b) and not _is_number(a) and abs(b[1]) > MAX_EXPONENT:
            raise _fail(f"the exponent in {_segment(src, node)} is beyond ±{MAX_EXPONENT:g}")
        if op == "**" and _is_number(a) and not _is_number(b) and a[1] <= 0.0:
            raise _fail(f"{_segment(src, node)}: a power with a varying exponent needs a "
                        f"positive base (else it and its derivatives are complex)")
        return _fold((op, a, b), src, node)
    if isinstance(node, ast.Call):
        if isinstance(node.func, ast.Attribute):
            raise _fail(f"attribute access ({_segment(src, node.func)}) is not allowed; "
                        f"call the functions by their plain names")
        if not isinstance(node.func, ast.Name):
            raise _fail(f"the call {_segment(src, node)} is not allowed (only the listed "
                        f"functions, called by name)")
        name = node.func.id
        if name not in FUNCTIONS:
            raise _fail(f"unknown function {name!r} in {_segment(src, node)}")
        if node.keywords:
            raise _fail(f"keyword arguments ({_segment(src, node)}) are not allowed")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise _fail(f"a starred argument ({_segment(src, arg)}) is not allowed")
        if len(node.args) != FUNCTIONS[name]:
            n = FUNCTIONS[name]
            raise _fail(f"{name} takes {n} argument{'s' if n > 1 else ''}, got "
                        f"{len(node.args)} in {_segment(src, node)}")
        args = tuple(_build(a, src, params, variables) for a in node.args)
        return _fold(("fn", name, args), src, node)
    what = _CONSTRUCTS.get(type(node), type(node).__name__)
    raise _fail(f"{what} ({_segment(src, node)}) is not allowed")


def _is_number(node: tuple) -> bool:
    return node[0] == "n"


def _fold(node: tuple, src: str, at: ast.AST) -> tuple:
    """A node whose operands are all numbers becomes one number (float arithmetic)."""
    operands = node[2] if node[0] == "fn" else node[1:]
    if not all(_is_number(a) for a in operands):
        return node
    with np.errstate(all="ignore"):
        value = float(_jet(node, {}, {})[0])
    if not math.isfinite(value):
        raise _fail(f"the constant part {_segment(src, at)} is not a finite number")
    return ("n", value)


# ------------------------------------------------------------------- derivative size
#
# SymPy differentiates without expanding: d(a·b) = da·b + a·db, dφ(a) = φ'(a)·da.  The sizes
# below follow these rules on the tree, in one direction along which every varying leaf
# moves, so D1 is about the summed size of all first partials and D2 of all second ones.
# A product of n factors has D2 ~ n³, a sin nested k deep D2 ~ k³: the cost SymPy would pay.


def _prod(p: int, q: int) -> int:
    """Size of p·q for sub-expressions of sizes p and q (0: identically zero)."""
    return p + q + 1 if p and q else 0


def _add(*sizes: int) -> int:
    """Size of the sum of sub-expressions (zero terms dropped)."""
    nonzero = [s for s in sizes if s]
    return sum(nonzero) + len(nonzero) - 1 if nonzero else 0


def _sizes(node: tuple, varying: frozenset[str]) -> tuple[int, int, int]:
    """(S, D1, D2): tree sizes of ``node``, its first and its second directional derivative
    (0: identically zero)."""
    tag = node[0]
    if tag == "n":
        return 1, 0, 0
    if tag in ("var", "par"):
        return (1, 1, 0) if node[1] in varying else (1, 0, 0)
    if tag == "neg":
        s, d1, d2 = _sizes(node[1], varying)
        return s + 1, d1 + (d1 > 0), d2 + (d2 > 0)
    if tag in ("+", "-"):
        (sa, a1, a2), (sb, b1, b2) = _sizes(node[1], varying), _sizes(node[2], varying)
        return sa + sb + 1, _add(a1, b1), _add(a2, b2)
    if tag in ("*", "/"):
        (sa, a1, a2), (sb, b1, b2) = _sizes(node[1], varying), _sizes(node[2], varying)
        if tag == "/":  # a/b = a·r, r = b**-1: dr = -r²·db, d²r = 2r³·db² - r²·d²b
            sr = sb + 2
            r1 = _prod(2 * sr + 2, b1)
            r2 = _add(_prod(3 * sr + 3, 2 * b1 + 1) if b1 else 0, _prod(2 * sr + 2, b2))
            sb, b1, b2 = sr, r1, r2
        d1 = _add(_prod(a1, sb), _prod(sa, b1))
        d2 = _add(_prod(a2, sb), 2 * _prod(a1, b1) + (1 if a1 and b1 else 0), _prod(sa, b2))
        return sa + sb + 1, d1, d2
    args = [_sizes(a, varying) for a in (node[2] if tag == "fn" else node[1:])]
    s = 1 + sum(a[0] for a in args)   # a function, or ** (a function of two arguments)
    p1 = s + 2                        # a first partial of φ, e.g. cos(a), c*a**(c - 1)
    p2 = 2 * s + 3                    # a second partial of φ
    d1 = _add(*(_prod(p1, a[1]) for a in args))
    d2 = _add(*(_prod(p2, _prod(a[1], b[1])) for a in args for b in args),
              *(_prod(p1, a[2]) for a in args))
    return s, d1, d2


@lru_cache(maxsize=4096)
def derivative_size(tree: tuple, varying: frozenset[str]) -> int:
    """Estimated size (tree nodes) of all first and second partials of ``tree`` over the
    names in ``varying`` as SymPy builds them, before any simplification (cached)."""
    _, d1, d2 = _sizes(tree, varying)
    return d1 + d2


def check_derivative_size(trees: tuple[tuple, ...], varying: frozenset[str],
                          field: str = "f") -> int:
    """The summed :func:`derivative_size` of ``trees``; ConfigError (path ``field``) naming
    the expression's size, the estimate and the limit if it is beyond
    :data:`MAX_DERIVATIVE_SIZE` (checked before any SymPy work)."""
    total = sum(derivative_size(t, varying) for t in trees)
    if total > MAX_DERIVATIVE_SIZE:
        nodes = sum(tree_size(t) for t in trees)
        raise ConfigError(field, f"the expression has {nodes} nodes and its first and second "
                          f"derivatives would have about {total:.3g}, beyond the limit of "
                          f"{MAX_DERIVATIVE_SIZE:,} (SymPy would take minutes or hours to "
                          f"derive them): multiply out products of many factors or use fewer "
                          f"factors, nest fewer functions and fractions, or write the plant "
                          f"as a hand-written kernel (docs/plants.md, section 2)")
    return total


# --------------------------------------------------------------------------- partials
#
# A jet is the 10-tuple (f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu): the value,
# gradient and Hessian over (x, v, u) of a sub-expression, in the order of Plant.derivs.

_H = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))   # Hessian entries of the jet
_NAN = (np.float64(math.nan),) * 10


def _const(c: float) -> tuple:
    return (np.float64(c),) + (_ZERO,) * 9


_ZERO = np.float64(0.0)


def _m(p: float, g: float) -> float:
    """p·g where a zero g (no dependence) stays zero even if p is infinite."""
    return p * g if g != 0.0 else _ZERO


def _unary(a: tuple, p0: float, p1: float, p2: float) -> tuple:
    """φ(a) from φ, φ', φ'' at a's value."""
    g = a[1:4]
    out = [p0, _m(p1, g[0]), _m(p1, g[1]), _m(p1, g[2])]
    for k, (i, j) in enumerate(_H):
        out.append(_m(p1, a[4 + k]) + _m(p2, g[i] * g[j]))
    return tuple(out)


def _binary(a: tuple, b: tuple, p: float, pa: float, pb: float, paa: float, pab: float,
            pbb: float) -> tuple:
    """φ(a, b) from φ and its first and second partials at (a, b)'s values."""
    ga, gb = a[1:4], b[1:4]
    out = [p] + [_m(pa, ga[i]) + _m(pb, gb[i]) for i in range(3)]
    for k, (i, j) in enumerate(_H):
        out.append(_m(pa, a[4 + k]) + _m(pb, b[4 + k]) + _m(paa, ga[i] * ga[j])
                   + _m(pab, ga[i] * gb[j] + gb[i] * ga[j]) + _m(pbb, gb[i] * gb[j]))
    return tuple(out)


def _pow_const(a: tuple, c: float) -> tuple:
    t = a[0]
    if c == 0.0:
        return _const(1.0)
    p1 = c * t ** (c - 1.0) if c != 1.0 else np.float64(1.0)
    p2 = c * (c - 1.0) * t ** (c - 2.0) if c != 1.0 else _ZERO
    return _unary(a, t ** c, p1, p2)


def _pow(a: tuple, b: tuple) -> tuple:
    if not any(b[1:]):   # constant exponent
        return _pow_const(a, b[0])
    t, s = a[0], b[0]
    if not t > 0.0:
        return _NAN      # t**s with a varying exponent is real only for t > 0
    p = t ** s
    lt = np.log(t)
    return _binary(a, b, p, s * t ** (s - 1.0), p * lt, s * (s - 1.0) * t ** (s - 2.0),
                   t ** (s - 1.0) * (1.0 + s * lt), p * lt * lt)


def _fn1(name: str, a: tuple) -> tuple:
    t = a[0]
    if name == "sin":
        s, c = np.sin(t), np.cos(t)
        return _unary(a, s, c, -s)
    if name == "cos":
        s, c = np.sin(t), np.cos(t)
        return _unary(a, c, -s, -c)
    if name == "tan":
        tt = np.tan(t)
        d = 1.0 + tt * tt
        return _unary(a, tt, d, 2.0 * tt * d)
    if name == "asin":
        r = 1.0 - t * t
        return _unary(a, np.arcsin(t), 1.0 / np.sqrt(r), t / r ** 1.5)
    if name == "acos":
        r = 1.0 - t * t
        return _unary(a, np.arccos(t), -1.0 / np.sqrt(r), -t / r ** 1.5)
    if name == "atan":
        r = 1.0 + t * t
        return _unary(a, np.arctan(t), 1.0 / r, -2.0 * t / (r * r))
    if name == "sinh":
        s, c = np.sinh(t), np.cosh(t)
        return _unary(a, s, c, s)
    if name == "cosh":
        s, c = np.sinh(t), np.cosh(t)
        return _unary(a, c, s, c)
    if name == "tanh":
        tt = np.tanh(t)
        d = 1.0 - tt * tt
        return _unary(a, tt, d, -2.0 * tt * d)
    if name == "exp":
        e = np.exp(t)
        return _unary(a, e, e, e)
    if name == "log":
        return _unary(a, np.log(t), 1.0 / t, -1.0 / (t * t))
    if name == "sqrt":
        s = np.sqrt(t)
        return _unary(a, s, 0.5 / s, -0.25 / (s * s * s))
    if name == "abs":
        return _unary(a, np.abs(t), np.sign(t), _ZERO)
    if name == "sign":
        return _unary(a, np.sign(t), _ZERO, _ZERO)
    raise AssertionError(name)


def _fn2(name: str, a: tuple, b: tuple) -> tuple:
    if name == "atan2":    # atan2(y, x) with y = a, x = b
        y, x = a[0], b[0]
        r2 = (x * x + y * y) ** 2
        return _binary(a, b, np.arctan2(y, x), x / (x * x + y * y), -y / (x * x + y * y),
                       -2.0 * x * y / r2, (y * y - x * x) / r2, 2.0 * x * y / r2)
    pick_a = a[0] > b[0] if name == "max" else a[0] < b[0]
    pick_b = b[0] > a[0] if name == "max" else b[0] < a[0]
    if pick_a:
        return a
    if pick_b:
        return b
    return tuple(0.5 * (p + q) for p, q in zip(a, b, strict=True))  # a tie: the mean


def _jet(node: tuple, point: Mapping[str, float], params: Mapping[str, float]) -> tuple:
    """The jet of ``node`` (IEEE arithmetic: call inside ``np.errstate(all="ignore")``)."""
    tag = node[0]
    if tag == "n":
        return _const(node[1])
    if tag == "var":
        out = [np.float64(point[node[1]])] + [_ZERO] * 9
        out[1 + VARIABLES.index(node[1])] = np.float64(1.0)
        return tuple(out)
    if tag == "par":
        return _const(params[node[1]])
    if tag == "neg":
        return tuple(-t for t in _jet(node[1], point, params))
    if tag == "fn":
        args = [_jet(a, point, params) for a in node[2]]
        return _fn1(node[1], *args) if len(args) == 1 else _fn2(node[1], *args)
    a = _jet(node[1], point, params)
    b = _jet(node[2], point, params)
    if tag == "+":
        return tuple(p + q for p, q in zip(a, b, strict=True))
    if tag == "-":
        return tuple(p - q for p, q in zip(a, b, strict=True))
    if tag == "*":
        return _binary(a, b, a[0] * b[0], b[0], a[0], _ZERO, np.float64(1.0), _ZERO)
    if tag == "/":
        t = b[0]
        return _binary(a, b, a[0] / t, 1.0 / t, -a[0] / (t * t), _ZERO, -1.0 / (t * t),
                       2.0 * a[0] / (t * t * t))
    if tag == "**":
        return _pow(a, b)
    raise AssertionError(tag)


def evaluate_partials(expr: ExpressionTree, x: float, v: float, u: float,
                      params: Mapping[str, float]) -> tuple[float, ...]:
    """(f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu) at one point, exactly up to
    rounding (NaN where a function leaves its domain, e.g. log of a negative number).
    At a kink of abs/sign/min/max the one-sided rules of the generated kernel apply:
    abs' = sign, sign' = 0, and a tie of min/max takes the mean of both sides."""
    point = {"x": float(x), "v": float(v), "u": float(u)}
    with np.errstate(all="ignore"):
        return tuple(float(t) for t in _jet(expr.tree, point, params))
