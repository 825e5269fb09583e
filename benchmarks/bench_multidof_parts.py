"""The parts of one newton iteration on a d > 1 horizon, timed apart (issue 20): ∇Φ and J
assembly (``evaluate`` with the band), ∇Φ alone, the banded LDLᵀ of J (the d > 1
kernels' ``band_ldlt`` and, for comparison, the generic linalg.band_ldlt_blocks they used
before), its solve, one line-search trial (``objective``: cost and ‖g‖) and a whole newton solve.

Plants: the two-link arm (engine/arm.py, generated ``vderivs``) and the d = 2, 3 Duffing
chains of tests/multidof_chain.py (hand-written); N = 6, 17, 30; Δt_h = 50 ms, the tamed
cost, nominal 0.3 sin(5t + c), start x = nominal, u = 0.5.  Each time is the best of
--repeat runs of a loop of --loops calls, in CPU time of this thread (µs per call; the
Python call of a jitted function, ~0.3-1 µs, included).  One thread.  Run:

    python benchmarks/bench_multidof_parts.py [--repeat 5] [--loops 2000]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from bench_common import table  # noqa: E402
from multidof_chain import DuffingChain  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine.arm import TwoLinkArm  # noqa: E402
from fptmpc.engine.linalg import band_ldlt_blocks  # noqa: E402

DT = 0.05


def problem(plant: engine.Plant, N: int) -> engine.HorizonProblem:
    d = plant.d
    t = DT * np.arange(3, N + 1)
    xn = 0.3 * np.sin(5.0 * t[:, None] + np.arange(d)[None, :])
    return engine.HorizonProblem(model=plant, cost=engine.TamedPowerCost(alpha_x=2.0), dt=DT,
                                 x_init=np.zeros((2, d)), x_nominal=xn)


def per_call(fn, loops: int, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(loops):
            fn()
        best = min(best, (time.thread_time() - t0) / loops)
    return best * 1e6


def parts(prob: engine.HorizonProblem, loops: int, repeat: int) -> list[str]:
    k = prob._k
    z = prob.initial_guess(0.5)
    x1, x2, xn, cp, th, dt = prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt
    grad, band = prob.grad_buf, prob.band_buf
    W = np.zeros_like(band)
    r = np.ones(prob.size)
    k.evaluate(z, x1, x2, xn, cp, th, dt, grad, band, True, False)
    k.band_ldlt(band, 0.0, 0.0, W, 1e-13)
    t_ev = per_call(lambda: k.evaluate(z, x1, x2, xn, cp, th, dt, grad, band, True, False),
                    loops, repeat)
    t_gr = per_call(lambda: k.evaluate(z, x1, x2, xn, cp, th, dt, grad, band, False, False),
                    loops, repeat)
    t_ld = per_call(lambda: k.band_ldlt(band, 0.0, 0.0, W, 1e-13), loops, repeat)
    band_ldlt_blocks(band, 0.0, 0.0, W, 1e-13, prob.d)
    t_l0 = per_call(lambda: band_ldlt_blocks(band, 0.0, 0.0, W, 1e-13, prob.d), loops,
                    repeat)
    t_so = per_call(lambda: k.band_ldlt_solve(W, r), loops, repeat)
    t_ob = per_call(lambda: k.objective(z, x1, x2, xn, cp, th, dt), loops, repeat)
    s = engine.HorizonSolver(prob, "newton", u_ini=0.5)
    res = s.solve()
    t_nw = per_call(s.solve, max(1, loops // 50), repeat)
    return [f"{t_ev:.2f}", f"{t_gr:.2f}", f"{t_ld:.2f}", f"{t_l0:.2f}", f"{t_so:.2f}",
            f"{t_ob:.2f}",
            f"{t_nw:.1f} ({res.iterations} it, {t_nw / max(res.iterations, 1):.1f}/it)"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--loops", type=int, default=2000)
    args = ap.parse_args()
    print(f"# bench_multidof_parts, load average {os.getloadavg()[0]:.1f}\n")
    plants = [("arm", TwoLinkArm()),
              ("chain d=2", DuffingChain(2, kc=20.0, m=0.9, k=90.0, l=0.4, b=0.7)),
              ("chain d=3", DuffingChain(3, kc=20.0, m=0.9, k=90.0, l=0.4, b=0.7))]
    rows = []
    for name, plant in plants:
        for N in (6, 17, 30):
            rows.append([name, str(N)] + parts(problem(plant, N), args.loops, args.repeat))
    print(table(["plant", "N", "∇Φ + J", "∇Φ", "LDLᵀ", "LDLᵀ (linalg.band_ldlt_blocks)",
                 "LDLᵀ solve", "objective",
                 "newton solve"], rows))
    print("\n(µs per call)")


if __name__ == "__main__":
    main()
