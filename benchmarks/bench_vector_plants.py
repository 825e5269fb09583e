"""Build time of expression plants with d = 1, 2, 3, 6 coordinates (issue 20).

A fresh process per measurement (numba warmed up first on an unrelated function, so its
one-time start-up is not charged to any plant), timed from ``ExpressionPlant(...)`` to the
first result of the jitted kernel:

* cold: an empty code cache: parse, SymPy (every first and second partial, shortening,
  CSE, source), write the module, numba compiles ``vf``, ``vderivs`` and ``affine``;
* warm: a second process on the same cache: the index names the module, numba loads the
  compiled functions from its disk cache (no SymPy).

d = 1 is timed twice: today's ``derivs`` (the 10-tuple kernel the d = 1 horizon uses) and
the d-coordinate ``vf``/``vderivs``/``affine`` of the same plant.  The plants are the
random fully actuated plants of tests/test_vector_plants.py (springs, sin/cos coupling,
cross products, damping, configuration-dependent input gains); the two-link arm
(engine.TwoLinkArm) is timed the same way.

Run:  python benchmarks/bench_vector_plants.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
import numpy as np
from numba import njit

@njit(cache=False)
def _warm(a):
    return a + 1.0
_warm(1.0)
from fptmpc import engine

d, kind = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(d)
t0 = time.perf_counter()
if kind == "arm":
    plant = engine.TwoLinkArm()
    d = 2
elif kind == "derivs":
    plant = engine.ExpressionPlant("(-k*x - c*sin(x)*v - s*x**3 + u*(1 + 0.3*cos(x)))/m",
                                   params={"k": 1.0, "c": 0.5, "s": 0.2, "m": 2.0})
else:
    q = [f"q{i + 1}" for i in range(d)] if d > 1 else ["x"]
    dot = [f"{n}_dot" for n in q] if d > 1 else ["v"]
    u = [f"u{i + 1}" for i in range(d)] if d > 1 else ["u"]
    params, f = {}, []
    for i in range(d):
        j, k = (i + 1) % d, (i + 2) % d
        for n in ("k", "c", "s", "b", "g"):
            params[f"{n}{i + 1}"] = float(np.round(rng.uniform(0.2, 2.0), 3))
        f.append(f"-k{i + 1}*{q[i]} + c{i + 1}*sin({q[j]} - {q[i]})*{dot[k]} "
                 f"- s{i + 1}*{q[i]}*{q[j]}**2 - b{i + 1}*{dot[i]}*cos({q[k]}) "
                 f"+ 0.1*{dot[j]}*{dot[k]} + {u[i]}*(1 + 0.3*cos({q[j]}))/g{i + 1}")
    plant = engine.ExpressionPlant(f=f, coords=q, inputs=u, params=params) if d > 1 else \
        engine.ExpressionPlant(f[0], params=params)
if kind == "derivs":
    type(plant).derivs(0.1, 0.2, 0.3, plant.theta)
else:
    z = np.full(d, 0.1)
    M = [np.empty(d)] + [np.empty((d, d)) for _ in range(9)]
    type(plant).vderivs(z, z, z, z, plant.theta, *M)
    type(plant).vf(z, z, z, plant.theta, M[0])
    type(plant).affine(z, z, plant.theta, M[0], M[1])
print(json.dumps({"s": time.perf_counter() - t0, "sympy": "sympy" in sys.modules}))
"""


def _run(cache: str, d: int, kind: str) -> dict:
    env = dict(os.environ, FPTMPC_CACHE_DIR=cache, NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", CHILD, str(d), kind], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cases = [("d = 1, derivs (today's kernel)", 1, "derivs"),
             ("d = 1, vf/vderivs/affine", 1, "vector"),
             ("d = 2", 2, "vector"), ("d = 3", 3, "vector"), ("d = 6", 6, "vector"),
             ("TwoLinkArm (d = 2)", 2, "arm")]
    print("| plant | cold (SymPy + compile) | warm (cache) | SymPy imported warm |")
    print("|---|---|---|---|")
    for label, d, kind in cases:
        cold, warm, sym = [], [], []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as cache:
                cold.append(_run(cache, d, kind)["s"])
                w = _run(cache, d, kind)
                warm.append(w["s"])
                sym.append(w["sympy"])
        print(f"| {label} | {statistics.median(cold):.2f} s | "
              f"{1000 * statistics.median(warm):.0f} ms | {'yes' if any(sym) else 'no'} |",
              flush=True)


if __name__ == "__main__":
    main()
