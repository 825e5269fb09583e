"""SymPy → numba for plants with d coordinates: q̈ = f(q, q̇, u; θ), q, u ∈ R^d.

From validated expression trees (one per coordinate, :mod:`fptmpc.engine.expression_tree`;
never from raw text) this module writes the source of one module with::

    @njit(cache=True, nogil=True, error_model="numpy")
    def vf(q, v, u, th, F):            # F (d,) = f
    def vderivs(q, v, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
    def affine(q, v, th, a, B):        # f = a + B u  (only when f is affine in u)
    IS_AFFINE = True | False

``Fq[i, j] = ∂f_i/∂q_j`` (likewise Fv, Fu); ``Hxy[j, k] = Σ_i lam_i ∂²f_i/∂x_j∂y_k``
(x, y ∈ {q, v, u}; row index = first variable).  Every entry of every output array is
written (zeros included), nothing is allocated.  Each f_i is printed from its tree as
written (it rounds like the same line of hand-written Python); the partials are taken by
SymPy, each shortened like the scalar plant's (:func:`expression_codegen._shortest`), and
common sub-expressions are shared (``sympy.cse``).  Affinity is decided symbolically:
f is affine in u iff no ∂f_i/∂u_j depends on any input (so ``abs(u1)``, whose derivative
is ``sign(u1)``, is not).

The module is cached exactly like a scalar expression plant's: written by
:func:`fptmpc.engine.codegen.load_module` as ``fptmpc_plant_<hash of its source>`` (so
numba's disk cache serves later processes), with an index file per (expressions, names,
generator version, SymPy version) in the same ``plant_index`` folder, so a second
process loads it without SymPy.

SymPy's work is bounded like a scalar plant's (:class:`expression_codegen.SympyBudget`):
the summed derivative size of all f_i is estimated before SymPy starts, the partials are
counted as they are built, the wall clock is checked between steps, and a RecursionError
becomes a ConfigError (path ``f``).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

from fptmpc.engine import codegen
from fptmpc.engine.expression_codegen import (
    SympyBudget,
    _from_index,
    _printer,
    _shortest,
    _sympy_functions,
    _write_index,
    guarded,
    tree_source,
)
from fptmpc.engine.expression_tree import ExpressionTree, check_derivative_size, tree_depth
from fptmpc.engine.fields import ConfigError

__all__ = ["VECTOR_GENERATOR_VERSION", "BLOCKS", "generate_vector_source", "vector_module"]

#: bump when the generated text changes for the same plant
VECTOR_GENERATOR_VERSION = "1"
#: the Hessian blocks of λᵀf, in the order of vderivs' arguments
BLOCKS = ("qq", "qv", "qu", "vv", "vu", "uu")

_LOCK = threading.Lock()


def _leaf_map(coords: Sequence[str], velocities: Sequence[str], inputs: Sequence[str],
              ) -> dict[str, str]:
    """Name in the expression -> local variable of the generated code."""
    out = {c: f"q_{j}" for j, c in enumerate(coords)}
    out.update({c: f"qd_{j}" for j, c in enumerate(velocities)})
    out.update({c: f"u_{j}" for j, c in enumerate(inputs)})
    return out


def _local_tree(node: tuple, leaves: Mapping[str, str], zero: frozenset[str] = frozenset(),
                ) -> tuple:
    """The tree with coordinate/velocity/input leaves renamed to local variables (and the
    names in ``zero`` replaced by the number 0); parameters stay ``("par", name)``."""
    tag = node[0]
    if tag in ("var", "par"):
        name = node[1]
        if name in zero:
            return ("n", 0.0)
        if name in leaves:
            return ("var", leaves[name])
        return ("par", name)
    if tag == "n":
        return node
    if tag == "neg":
        return ("neg", _local_tree(node[1], leaves, zero))
    if tag == "fn":
        return ("fn", node[1], tuple(_local_tree(a, leaves, zero) for a in node[2]))
    return (tag, _local_tree(node[1], leaves, zero), _local_tree(node[2], leaves, zero))


def _sympy_tree(sp: Any, node: tuple, symbols: Mapping[str, Any], fns: Mapping[str, Any]) -> Any:
    tag = node[0]
    if tag == "n":
        return sp.Rational(repr(node[1])) if node[1] != int(node[1]) else sp.Integer(int(node[1]))
    if tag == "var":
        return symbols[node[1]]
    if tag == "par":
        return symbols[f"p_{node[1]}"]
    if tag == "neg":
        return -_sympy_tree(sp, node[1], symbols, fns)
    if tag == "fn":
        return fns[node[1]](*(_sympy_tree(sp, a, symbols, fns) for a in node[2]))
    a, b = _sympy_tree(sp, node[1], symbols, fns), _sympy_tree(sp, node[2], symbols, fns)
    if tag == "+":
        return a + b
    if tag == "-":
        return a - b
    if tag == "*":
        return a * b
    return a / b if tag == "/" else a ** b


def _cse_lines(sp: Any, pr: Any, exprs: list[Any], indent: str = "    ") -> tuple[list[str],
                                                                                 list[str]]:
    """(lines of shared temporaries, printed reduced expressions); a reciprocal 1/p of a
    symbol stays a division where it is used (rounds like hand-written code)."""
    if not exprs:
        return [], []
    replacements, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("_t"), order="canonical")
    keep, inline = [], {}
    for s, e in replacements:
        e = e.xreplace(inline)
        if e.is_Pow and e.exp == -1 and e.base.is_Symbol:
            inline[s] = e
        else:
            keep.append((s, e))
    lines = [f"{indent}{s} = {pr.doprint(e)}" for s, e in keep]
    return lines, [pr.doprint(e.xreplace(inline)) for e in reduced]


def generate_vector_source(trees: Sequence[tuple], coords: Sequence[str],
                           velocities: Sequence[str], inputs: Sequence[str],
                           param_names: Sequence[str], title: str = "",
                           budget: SympyBudget | None = None) -> str:
    """The module text of ``vf``/``vderivs``/``affine`` for f_i = ``trees[i]``.

    ``trees``: expression trees whose leaves name the coordinates, velocities, inputs and
    parameters; ``th`` is ordered as ``param_names``.  ConfigError (path ``f``) if a
    derivative is complex, or too big or too slow to derive (see the module docstring)."""
    check_derivative_size(tuple(trees), frozenset(coords) | frozenset(velocities)
                          | frozenset(inputs))
    budget = SympyBudget() if budget is None else budget
    depth = max((tree_depth(t) for t in trees), default=0)
    return guarded(depth, lambda: _generate_vector_source(
        trees, coords, velocities, inputs, param_names, title, budget))


def _generate_vector_source(trees: Sequence[tuple], coords: Sequence[str],
                            velocities: Sequence[str], inputs: Sequence[str],
                            param_names: Sequence[str], title: str,
                            budget: SympyBudget) -> str:
    import sympy as sp

    d = len(trees)
    assert len(coords) == len(velocities) == len(inputs) == d
    leaves = _leaf_map(coords, velocities, inputs)
    local = [_local_tree(t, leaves) for t in trees]
    qs = [sp.Symbol(f"q_{j}", real=True) for j in range(d)]
    vs = [sp.Symbol(f"qd_{j}", real=True) for j in range(d)]
    us = [sp.Symbol(f"u_{j}", real=True) for j in range(d)]
    lams = [sp.Symbol(f"lam_{i}", real=True) for i in range(d)]
    symbols = {str(s): s for s in qs + vs + us}
    symbols.update({f"p_{p}": sp.Symbol(f"p_{p}", real=True) for p in param_names})
    fns = _sympy_functions(sp)
    fs = [_sympy_tree(sp, t, symbols, fns) for t in local]
    groups = {"q": qs, "v": vs, "u": us}
    # first partials: jac[g][i][j] = ∂f_i/∂g_j; affinity before any Dirac term is dropped
    raw_fu = [[sp.diff(f, s) for s in us] for f in fs]
    for row in raw_fu:
        budget.count(row, "the input partials")
    uset = set(us)
    is_affine = all(not (e.free_symbols & uset) for row in raw_fu for e in row)

    def first(f: Any, s: Any) -> Any:
        e = sp.diff(f, s)
        budget.count((e,), "a first partial")
        e = _shortest(sp, e)
        budget.tick("simplifying a first partial")
        return e

    jac = {g: [[first(f, s) for s in groups[g]] for f in fs] for g in "qv"}
    jac["u"] = [[_shortest(sp, e) for e in row] for row in raw_fu]
    budget.tick("simplifying the input partials")
    hess: dict[str, list[list[Any]]] = {}
    for block in BLOCKS:
        a, b = block[0], block[1]
        sym = a == b
        h = [[sp.S.Zero] * d for _ in range(d)]
        for j in range(d):
            for k in range(j if sym else 0, d):
                terms = []
                for i in range(d):
                    e = jac[a][i][j]
                    if e == 0:
                        continue
                    s = sp.diff(e, groups[b][k])
                    budget.count((s,), "a second partial")
                    s = _shortest(sp, s)
                    budget.tick("simplifying a second partial")
                    if s != 0:
                        terms.append(lams[i] * s)
                h[j][k] = sp.Add(*terms)
        hess[block] = h
    every = [e for g in "qvu" for row in jac[g] for e in row]
    every += [e for blk in BLOCKS for row in hess[blk] for e in row]
    if any(e.has(sp.I) for e in every):
        raise ConfigError("f", "the derivatives of f are complex (a square root or logarithm "
                          "of a negative number, a power of a negative base?); write f so that "
                          "it is real for real coordinates, velocities and inputs")
    pr = _printer(sp)
    used_params = set()

    def collect(node: tuple) -> None:
        if node[0] == "par":
            used_params.add(node[1])
        elif node[0] == "neg":
            collect(node[1])
        elif node[0] == "fn":
            for a in node[2]:
                collect(a)
        elif node[0] != "n" and node[0] != "var":
            collect(node[1])
            collect(node[2])

    for t in local:
        collect(t)

    def reads(with_u: bool, with_lam: bool) -> list[str]:
        out = [f"    q_{j} = q[{j}]" for j in range(d)]
        out += [f"    qd_{j} = v[{j}]" for j in range(d)]
        if with_u:
            out += [f"    u_{j} = u[{j}]" for j in range(d)]
        if with_lam:
            out += [f"    lam_{i} = lam[{i}]" for i in range(d)]
        out += [f"    p_{n} = th[{i}]" for i, n in enumerate(param_names) if n in used_params]
        return out

    jit = '@njit(cache=True, nogil=True, error_model="numpy")'
    lines = [
        f'"""Generated by fptmpc.engine.vector_codegen (version {VECTOR_GENERATOR_VERSION}); '
        f"do not edit.",
        "",
        title or "q'' = f(q, q', u)",
        '"""',
        "",
        "import math  # noqa: F401",
        "",
        "from numba import njit",
        "",
        f"D = {d}",
        f"COORDS = {tuple(coords)!r}",
        f"VELOCITIES = {tuple(velocities)!r}",
        f"INPUTS = {tuple(inputs)!r}",
        f"PARAMS = {tuple(param_names)!r}",
        f"IS_AFFINE = {is_affine!r}",
        "",
        "",
        jit,
        "def vf(q, v, u, th, F):",
        "    # F (d,) = f(q, v, u)",
        *reads(True, False),
        *(f"    F[{i}] = {tree_source(t)}" for i, t in enumerate(local)),
        "",
        "",
        jit,
        "def vderivs(q, v, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):",
        "    # F = f; Fq[i, j] = df_i/dq_j (v, u alike); Hxy[j, k] = sum_i lam_i "
        "d2f_i/dx_j dy_k",
        *reads(True, True),
        *(f"    F[{i}] = {tree_source(t)}" for i, t in enumerate(local)),
    ]
    outputs: list[tuple[str, Any]] = []
    for g in "qvu":
        outputs += [(f"F{g}[{i}, {j}]", jac[g][i][j]) for i in range(d) for j in range(d)]
    mirrors: list[str] = []
    for blk in BLOCKS:
        name = f"H{blk}"
        for j in range(d):
            for k in range(d):
                if blk[0] == blk[1] and k < j:
                    continue
                outputs.append((f"{name}[{j}, {k}]", hess[blk][j][k]))
                if blk[0] == blk[1] and k > j:
                    mirrors.append(f"    {name}[{k}, {j}] = {name}[{j}, {k}]")
    nonzero = [(t, e) for t, e in outputs if e != 0]
    temps, printed = _cse_lines(sp, pr, [e for _, e in nonzero])
    budget.tick("sharing common sub-expressions")
    lines += temps
    lines += [f"    {t} = {p}" for (t, _), p in zip(nonzero, printed, strict=True)]
    lines += [f"    {t} = 0.0" for t, e in outputs if e == 0]
    lines += mirrors
    if is_affine:
        zero = frozenset(inputs)
        a_trees = [_local_tree(t, leaves, zero) for t in trees]
        b_out = [(f"B[{i}, {j}]", jac["u"][i][j]) for i in range(d) for j in range(d)]
        b_nz = [(t, e) for t, e in b_out if e != 0]
        temps, printed = _cse_lines(sp, pr, [e for _, e in b_nz])
        lines += [
            "",
            "",
            jit,
            "def affine(q, v, th, a, B):",
            "    # f(q, v, u) = a + B u",
            *reads(False, False),
            *(f"    a[{i}] = {tree_source(t)}" for i, t in enumerate(a_trees)),
            *temps,
            *(f"    {t} = {p}" for (t, _), p in zip(b_nz, printed, strict=True)),
            *(f"    {t} = 0.0" for t, e in b_out if e == 0),
        ]
    return "\n".join(lines) + "\n"


@lru_cache(maxsize=1)
def _generator_text() -> str:
    """This module's, the scalar generator's and the parser's source (a changed generator
    never reuses an index)."""
    from fptmpc.engine import expression_codegen, expression_tree

    return Path(__file__).read_text() + "".join(
        Path(m.__file__).read_text() for m in (expression_codegen, expression_tree))


def vector_module(exprs: Sequence[ExpressionTree], coords: Sequence[str],
                  velocities: Sequence[str], inputs: Sequence[str],
                  param_names: Sequence[str]) -> ModuleType:
    """The generated module of f_i = ``exprs[i]`` (from the index, else generated now)."""
    try:
        sympy_version = metadata.version("sympy")
    except metadata.PackageNotFoundError:  # pragma: no cover - sympy is a dependency
        sympy_version = "?"
    canon = "\n".join(e.canonical for e in exprs)
    names = "|".join(",".join(n) for n in (coords, velocities, inputs, param_names))
    with _LOCK:
        key = codegen.source_hash("vector", VECTOR_GENERATOR_VERSION, _generator_text(),
                                  sympy_version, canon, names)
        folder = codegen.cache_dir() / "plant_index"
        folder.mkdir(exist_ok=True)
        index = folder / f"{key}.txt"
        found = _from_index(index)
        if found is not None:
            return codegen.load_module(*found)
        title = "\n".join(f"{c}'' = {e.canonical}" for c, e in zip(coords, exprs, strict=True))
        source = generate_vector_source([e.tree for e in exprs], coords, velocities, inputs,
                                        param_names, title=title)
        found = ("fptmpc_plant_" + codegen.source_hash(source), source)
        module = codegen.load_module(*found)
        _write_index(index, found[0])
        return module
