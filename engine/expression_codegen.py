"""SymPy → numba: the ten partials of an expression plant as one generated kernel.

From a validated :class:`fptmpc.engine.expression_tree.ExpressionTree` (never
from the raw text) a SymPy expression is built node by node; its nine first and
second partials over (x, v, u) are taken symbolically, each simplified (kept
only where that shortens it; ``sympy.simplify`` only for short ones, see
:data:`SIMPLIFY_MAX_OPS`), common sub-expressions are shared across them
(``sympy.cse``), and f itself is printed from the tree as written (so it rounds
like the same line of hand-written Python).  The result is the source of one
module with::

    @njit(cache=True, nogil=True, error_model="numpy")
    def derivs(x, v, u, th):  # -> (f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu)

``th`` holds the parameters in the order given (sorted names).  The module is
written by :func:`fptmpc.engine.codegen.load_module` under the name
``fptmpc_plant_<hash of its source>``, so numba's disk cache serves every later
process.  A small index file per (expression, parameter names, generator
version) names that module, so a second process loads it without SymPy.

SymPy's work is bounded (:class:`SympyBudget`): before any of it the tree's derivative size
is estimated (:func:`fptmpc.engine.expression_tree.check_derivative_size`, refused beyond
``MAX_DERIVATIVE_SIZE``); while the partials are built their real size is counted
(refused beyond :data:`MAX_BUILT_NODES`) and the wall clock is checked between steps (each
derivative, each simplification, the common sub-expressions), refused after
:data:`SYMPY_SECONDS`.  The checks are cooperative: one SymPy call is not interrupted, the
size limits keep each call short.  A RecursionError inside SymPy becomes a ConfigError.

At the kinks of abs/sign/min/max the generated partials use abs' = sign,
sign' = 0 (the Dirac terms are dropped) and a min/max tie weighs both sides
1/2 (SymPy's Heaviside(0) = 1/2).  ``error_model="numpy"``: a division by zero
gives inf/NaN (caught by the loop's divergence checks) instead of raising.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from fptmpc.engine import codegen
from fptmpc.engine.expression_tree import (
    MAX_DEPTH,
    VARIABLES,
    ExpressionTree,
    check_derivative_size,
    tree_depth,
)
from fptmpc.engine.fields import ConfigError

__all__ = ["GENERATOR_VERSION", "SIMPLIFY_MAX_OPS", "SYMPY_SECONDS", "MAX_BUILT_NODES",
           "SympyBudget", "generate_source", "load_derivs", "module_for", "to_sympy",
           "tree_source"]

#: bump when the generated text changes for the same expression
GENERATOR_VERSION = "1"

_LOCK = threading.Lock()


def _sympy_functions(sp: Any) -> dict[str, Any]:
    return {"sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "asin": sp.asin, "acos": sp.acos,
            "atan": sp.atan, "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
            "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign,
            "atan2": sp.atan2, "min": sp.Min, "max": sp.Max}


def to_sympy(expr: ExpressionTree) -> tuple[Any, dict[str, Any]]:
    """The SymPy expression of ``expr`` and its symbols by name (x, v, u, p_<param>)."""
    import sympy as sp

    symbols = {name: sp.Symbol(name, real=True) for name in VARIABLES}
    symbols.update({p: sp.Symbol(f"p_{p}", real=True) for p in expr.params})
    fns = _sympy_functions(sp)

    def build(node: tuple) -> Any:
        tag = node[0]
        if tag == "n":
            # the float's shortest decimal text, as an exact rational (0.2 -> 1/5)
            return sp.Rational(repr(node[1])) if node[1] != int(node[1]) else \
                sp.Integer(int(node[1]))
        if tag in ("var", "par"):
            return symbols[node[1]]
        if tag == "neg":
            return -build(node[1])
        if tag == "fn":
            return fns[node[1]](*(build(a) for a in node[2]))
        a, b = build(node[1]), build(node[2])
        return {"+": a + b, "-": a - b, "*": a * b}[tag] if tag in "+-*" else \
            (a / b if tag == "/" else a ** b)

    return build(expr.tree), symbols


#: wall-clock budget of one plant's SymPy work [s]; the environment variable
#: FPTMPC_SYMPY_SECONDS overrides it (a last resort: the size limits refuse first)
SYMPY_SECONDS = 300.0
#: largest summed size (SymPy tree nodes) of the partials as they are built
MAX_BUILT_NODES = 400_000


class SympyBudget:
    """Cooperative limits of one plant's SymPy work: :meth:`tick` between steps refuses
    after ``seconds`` of wall-clock time, :meth:`count` refuses partials whose summed size
    grows beyond :data:`MAX_BUILT_NODES`; both raise ConfigError (path ``f``)."""

    def __init__(self, seconds: float | None = None) -> None:
        if seconds is None:
            try:
                seconds = float(os.environ.get("FPTMPC_SYMPY_SECONDS", SYMPY_SECONDS))
            except ValueError:
                seconds = SYMPY_SECONDS
        self.seconds = seconds
        self.deadline = time.monotonic() + seconds
        self.nodes = 0

    def tick(self, step: str) -> None:
        """Refuse if the budget's time is spent (``step``: what was just done)."""
        if time.monotonic() > self.deadline:
            raise ConfigError("f", f"deriving the partials of f took more than "
                              f"{self.seconds:g} s (stopped after {step}); write f with "
                              f"fewer factors or nested functions, or raise the budget with "
                              f"the environment variable FPTMPC_SYMPY_SECONDS")

    def count(self, exprs: Iterable[Any], step: str) -> None:
        """Add the tree sizes of ``exprs`` (SymPy expressions) and refuse beyond the limit."""
        import sympy as sp

        for e in exprs:
            for _ in sp.preorder_traversal(e):
                self.nodes += 1
                if self.nodes > MAX_BUILT_NODES:
                    raise ConfigError("f", f"the partials of f grew beyond "
                                      f"{MAX_BUILT_NODES:,} nodes while SymPy built them "
                                      f"({step}); multiply out products of many factors "
                                      f"or use fewer factors, nest fewer functions and "
                                      f"fractions")
        self.tick(step)


def guarded(expr_depth: int, work: Callable[[], Any]) -> Any:
    """``work()`` with a RecursionError inside SymPy turned into a ConfigError (path ``f``)
    naming the expression's nesting depth."""
    try:
        return work()
    except RecursionError:
        raise ConfigError("f", f"SymPy ran out of recursion depth on f (nested {expr_depth} "
                          f"levels; at most {MAX_DEPTH} are accepted, deeply nested fractions "
                          f"or functions may need fewer): nest fewer functions and fractions, "
                          f"or multiply out") from None


#: partials with more operations than this skip sympy.simplify (whose time can grow
#: without bound on long expressions) and get only the cheap rewrites
SIMPLIFY_MAX_OPS = 30
#: nor partials with a power beyond this (simplify expands (x + v)**300 for seconds)
SIMPLIFY_MAX_EXPONENT = 16


def _shortest(sp: Any, e: Any) -> Any:
    """The shortest (fewest operations) of ``e`` and some simplifications of it; Dirac
    terms (derivatives of sign and Heaviside) are dropped first."""
    e = e.replace(sp.DiracDelta, lambda *args: sp.S.Zero)
    best, best_ops = e, sp.count_ops(e)
    rewrites = [sp.factor_terms]
    big_power = any(p.exp.is_Number and abs(p.exp) > SIMPLIFY_MAX_EXPONENT
                    for p in e.atoms(sp.Pow))
    if best_ops <= SIMPLIFY_MAX_OPS and not big_power:
        rewrites.append(sp.simplify)
    for rewrite in rewrites:
        try:
            cand = rewrite(e)
        except Exception:  # noqa: BLE001 - simplification is an optimisation only
            continue
        ops = sp.count_ops(cand)
        if ops < best_ops:
            best, best_ops = cand, ops
    return best


def _to_float(value: Any, shown: Any) -> float:
    """``value()`` as a finite float, or ValueError naming the coefficient ``shown`` (a
    SymPy number)."""
    try:
        out = float(value())
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise ConfigError("f", f"a coefficient of f or of its derivatives ({shown.evalf(3)}) "
                         f"is beyond the range of a float; scale the expression's "
                         f"constants or parameters")
    return out


def _printer(sp: Any) -> Any:
    from sympy.printing.pycode import PythonCodePrinter

    class _NumbaPrinter(PythonCodePrinter):
        """Python source numba compiles: math.* functions, float literals for kinks."""

        def _print_sign(self, e: Any) -> str:
            a = self._print(e.args[0])
            return f"(1.0 if ({a}) > 0.0 else (-1.0 if ({a}) < 0.0 else 0.0))"

        def _print_Heaviside(self, e: Any) -> str:
            a = self._print(e.args[0])
            return f"(1.0 if ({a}) > 0.0 else (0.0 if ({a}) < 0.0 else 0.5))"

        def _print_Integer(self, e: Any) -> str:
            # small integers stay integers (x**3 is then repeated multiplication); big
            # ones become floats (numba's int64 would overflow)
            n = int(e)
            if abs(n) < 2**31:
                return str(n)
            return repr(_to_float(lambda: float(n), e))

        def _print_Rational(self, e: Any) -> str:
            p, q = int(e.p), int(e.q)
            if abs(p) < 2**31 and q < 2**31:
                return f"{p}/{q}"
            return repr(_to_float(lambda: p / q, e))  # exact-rounded, also subnormal

    return _NumbaPrinter({"fully_qualified_modules": True, "strict": True})


def tree_source(node: tuple) -> str:
    """Python source of a tree, fully parenthesised: f is computed in the order it was
    written (so ``(-k*x - l*x**3 - b*v + u)/m`` rounds like the same line of Python)."""
    tag = node[0]
    if tag == "n":
        c = node[1]
        return str(int(c)) if c == int(c) and abs(c) < 2**31 else repr(c)
    if tag == "var":
        return node[1]
    if tag == "par":
        return f"p_{node[1]}"
    if tag == "neg":
        return f"(-{tree_source(node[1])})"
    if tag == "fn":
        name, args = node[1], [tree_source(a) for a in node[2]]
        if name == "sign":
            a = args[0]
            return f"(1.0 if {a} > 0.0 else (-1.0 if {a} < 0.0 else 0.0))"
        if name in ("abs", "min", "max"):
            return f"{name}({', '.join(args)})"
        return f"math.{name}({', '.join(args)})"
    return f"({tree_source(node[1])} {tag} {tree_source(node[2])})"


def _partials(sp: Any, expr: ExpressionTree, budget: SympyBudget) -> list[Any]:
    """The 9 first and second partials (f_x ... f_uu) as SymPy expressions."""
    f, sym = to_sympy(expr)
    x, v, u = (sym[n] for n in VARIABLES)
    first = [sp.diff(f, s) for s in (x, v, u)]
    budget.count(first, "the first partials")
    second = []
    for i, s in ((0, x), (0, v), (0, u), (1, v), (1, u), (2, u)):
        second.append(sp.diff(first[i], s))
        budget.count(second[-1:], "a second partial")
    out = []
    for e in first + second:
        out.append(_shortest(sp, e))
        budget.tick("simplifying a partial")
    return out


def generate_source(expr: ExpressionTree, param_names: tuple[str, ...],
                    budget: SympyBudget | None = None) -> str:
    """The module text of ``derivs`` for ``expr`` with ``th`` ordered as ``param_names``.

    ConfigError (path ``f``) if the derivatives are too big to derive (estimated before
    SymPy starts, counted while it works), take longer than the budget (:class:`SympyBudget`,
    default :data:`SYMPY_SECONDS`), exhaust the recursion limit or are complex."""
    check_derivative_size((expr.tree,), frozenset(VARIABLES))
    budget = SympyBudget() if budget is None else budget
    return guarded(tree_depth(expr.tree), lambda: _generate_source(expr, param_names, budget))


def _generate_source(expr: ExpressionTree, param_names: tuple[str, ...],
                     budget: SympyBudget) -> str:
    import sympy as sp

    partials = _partials(sp, expr, budget)
    if any(e.has(sp.I) for e in partials):
        raise ConfigError("f", f"the derivatives of {expr.canonical!r} are complex (a square "
                         f"root or logarithm of a negative number, a power of a negative "
                         f"base?); write f so that it is real for real x, v, u")
    replacements, reduced = sp.cse(partials, symbols=sp.numbered_symbols("_t"),
                                   order="canonical")
    budget.tick("sharing common sub-expressions")
    # a reciprocal 1/p stays a division where it is used (rounds like hand-written code)
    keep, inline = [], {}
    for s, e in replacements:
        e = e.xreplace(inline)
        if e.is_Pow and e.exp == -1 and e.base.is_Symbol:
            inline[s] = e
        else:
            keep.append((s, e))
    reduced = [e.xreplace(inline) for e in reduced]
    pr = _printer(sp)
    lines = [
        f'"""Generated by fptmpc.engine.expression_codegen (version {GENERATOR_VERSION}); '
        f'do not edit.',
        "",
        f"x'' = {expr.canonical}",
        '"""',
        "",
        "import math  # noqa: F401",
        "",
        "from numba import njit",
        "",
        f"PARAMS = {tuple(param_names)!r}",
        f"EXPRESSION = {expr.canonical!r}",
        "",
        "",
        '@njit(cache=True, nogil=True, error_model="numpy")',
        "def derivs(x, v, u, th):",
        "    # -> (f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu)",
    ]
    used = set(expr.params)
    for i, name in enumerate(param_names):
        if name in used:
            lines.append(f"    p_{name} = th[{i}]")
    lines.append(f"    f = {tree_source(expr.tree)}")
    for s, e in keep:
        lines.append(f"    {s} = {pr.doprint(e)}")
    terms = ",\n        ".join(["float(f)"] + [_as_float(pr.doprint(e)) for e in reduced])
    lines.append(f"    return (\n        {terms},\n    )")
    return "\n".join(lines) + "\n"


def _as_float(text: str) -> str:
    """A returned term as a float (numba: one float64 10-tuple for every plant)."""
    try:
        return repr(float(text))
    except ValueError:
        return f"float({text})"


@lru_cache(maxsize=1)
def _generator_text() -> str:
    """This module's and the parser's source: a changed generator never reuses an index."""
    from fptmpc.engine import expression_tree

    return Path(__file__).read_text() + Path(expression_tree.__file__).read_text()


def _index_path(expr: ExpressionTree, param_names: tuple[str, ...]) -> Any:
    try:
        sympy_version = metadata.version("sympy")
    except metadata.PackageNotFoundError:  # pragma: no cover - sympy is a dependency
        sympy_version = "?"
    key = codegen.source_hash(GENERATOR_VERSION, _generator_text(), sympy_version,
                              expr.canonical, ",".join(param_names))
    return codegen.cache_subdir("plant_index") / f"{key}.txt"


def _from_index(path: Any) -> tuple[str, str] | None:
    """(module name, source) recorded for this key, if both files are there, intact and
    authenticated (codegen.read_authenticated)."""
    name = codegen.read_authenticated(path)
    source = None if name is None else codegen.read_module_source(name.decode())
    if source is None or name.decode() != "fptmpc_plant_" + codegen.source_hash(source):
        return None
    return name.decode(), source


def _write_index(path: Any, name: str) -> None:
    codegen.write_authenticated(path, name.encode())


def module_for(expr: ExpressionTree, param_names: tuple[str, ...]) -> Any:
    """The generated module of ``expr`` (from the index, else generated now and indexed)."""
    with _LOCK:
        index = _index_path(expr, param_names)
        found = _from_index(index)
        if found is None:
            source = generate_source(expr, param_names)
            found = ("fptmpc_plant_" + codegen.source_hash(source), source)
            module = codegen.load_module(*found)
            _write_index(index, found[0])
            return module
        return codegen.load_module(*found)


def load_derivs(expr: ExpressionTree, param_names: tuple[str, ...]) -> Any:
    """The jitted ``derivs`` of ``expr`` (numba compiles or loads it on its first call)."""
    return module_for(expr, param_names).derivs
