"""Cost of the bounds on SymPy's work (issue 24): normal plants before and after.

For each plant the generated source is built twice per round, alternately: once with the
real :class:`fptmpc.engine.expression_codegen.SympyBudget` (size counts and clock checks
between steps, the derivative-size estimate and depth check before SymPy) and once with a
budget whose checks do nothing (the SymPy work of the code before the bounds).  SymPy's
cache is cleared before each build, so both do the full work.  Both must give the same
source (same module hash, so the numba caches stay valid); the script checks it.

Plants: the pendulum, the expression Duffing and van der Pol (d = 1), the random plants of
tests/test_vector_plants.py with d = 2, 3, 6 and engine.TwoLinkArm.

Run:  python benchmarks/bench_expression_budget.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fptmpc.engine import expression_codegen as ec  # noqa: E402
from fptmpc.engine import vector_codegen as vc  # noqa: E402
from fptmpc.engine.arm import ARM_EQUATIONS, TwoLinkArm  # noqa: E402
from fptmpc.engine.expression_tree import (  # noqa: E402
    VARIABLES,
    check_derivative_size,
    parse_expression,
    tree_depth,
)

SCALAR = {
    "pendulum": ("-(g/l)*sin(x) - c*v + u/(m*l**2)", ("c", "g", "l", "m")),
    "duffing": ("(-k*x - l*x**3 - b*v + u)/m", ("b", "k", "l", "m")),
    "vanderpol": ("mu*(1 - x**2)*v - x + u", ("mu",)),
}


class _NoBudget(ec.SympyBudget):
    """The checks switched off: the work of the generator before the bounds."""

    def tick(self, step: str) -> None:
        pass

    def count(self, exprs, step: str) -> None:
        pass


def _cases() -> dict:
    from test_vector_plants import random_plant

    out = {}
    for name, (f, names) in SCALAR.items():
        expr = parse_expression(f)
        out[name] = (lambda b, e=expr, n=names: ec.generate_source(e, n, budget=b),
                     lambda e=expr: check_derivative_size((e.tree,), frozenset(VARIABLES)))
    vector = {}
    for d in (2, 3, 6):
        cls = type(random_plant(d, seed=d))
        vector[f"random d={d}"] = (cls._exprs, cls.COORDS,
                                   tuple(c + "_dot" for c in cls.COORDS), cls.INPUTS,
                                   cls._names)
    vector["TwoLinkArm"] = (tuple(parse_expression(t) for t in ARM_EQUATIONS),
                            TwoLinkArm.COORDS, ("q1_dot", "q2_dot"), TwoLinkArm.INPUTS,
                            tuple(p.name for p in TwoLinkArm.PARAMS))
    for name, (exprs, c, v, u, n) in vector.items():
        trees = [e.tree for e in exprs]
        title = "\n".join(f"{a}'' = {e.canonical}" for a, e in zip(c, exprs, strict=True))
        out[name] = (
            lambda b, t=trees, c=c, v=v, u=u, n=n, title=title:
                vc.generate_vector_source(t, c, v, u, n, title=title, budget=b),
            lambda t=tuple(trees), c=c, v=v, u=u:
                (check_derivative_size(t, frozenset(c) | frozenset(v) | frozenset(u)),
                 [tree_depth(x) for x in t]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from sympy.core.cache import clear_cache

    print(f"{'plant':<14} {'estimate':>9} {'checks':>8} {'before':>8} {'after':>8} "
          f"{'ratio':>6}  source")
    for name, (build, precheck) in _cases().items():
        t0 = time.perf_counter()
        for _ in range(100):
            precheck()
        pre = (time.perf_counter() - t0) / 100
        before, after, hashes = [], [], set()
        for _ in range(args.repeat):
            for budget, out in ((_NoBudget(), before), (None, after)):
                clear_cache()
                t0 = time.perf_counter()
                src = build(budget)
                out.append(time.perf_counter() - t0)
                hashes.add(hashlib.sha256(src.encode()).hexdigest()[:16])
        est = precheck()
        est = est[0] if isinstance(est, tuple) else est
        b, a = statistics.median(before), statistics.median(after)
        same = "same" if len(hashes) == 1 else "DIFFERS"
        print(f"{name:<14} {est:>9,} {pre * 1e6:>6.0f}us {b:>7.2f}s {a:>7.2f}s "
              f"{a / b:>6.2f}  {same} {'/'.join(sorted(hashes))}")


if __name__ == "__main__":
    main()
