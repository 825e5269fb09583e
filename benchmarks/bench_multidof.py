"""Horizon NLP with d coordinates (issue 20): cost per fpt iteration and per newton solve for
d = 1, 2, 3, 6 at N = 6 and N = 1000 with the exponent of t ∝ d^p (over d = 2, 3, 6), and
newton against IPOPT on 25 random horizons of a d = 2 plant.

d = 1 is the paper's horizon (Duffing of Table 1, bench_common.paper_problem, its own
kernels); d > 1 the chain of d Duffing oscillators of tests/multidof_chain.py (k_c = 20
N/m between neighbours, the Table 1 generator's m, k, l, b on every coordinate), the same
tamed cost, x^N_c = 0.4 sin(5t + c), start at rest.  Per-iteration time of fpt (tol = 0,
safe A_opt): (t(2k) − t(k))/k.  newton from u = 0.5 (its default tolerance 1e-10), best of
--repeat; both in CPU time of this thread (the Python call of solve included).  newton
vs IPOPT: random chain parameters and nominal (tests/multidof_chain.py
random_chain), N uniform in 6..30, both from the same start; the time of each is the CPU
time of this thread for the solver call (:func:`cpu_times`; on a shared machine a wall
clock charges the other jobs' time slices to the longer IPOPT solves) and, for
comparison, the wall-clock ``HorizonSolution.time_s``, best of --repeat each.

One thread.  Run:

    python benchmarks/bench_multidof.py [--repeat 5] [--only scaling|ipopt]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import argparse  # noqa: E402
import datetime  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from bench_common import COST, DT, best_time, fmt_t, loglog_slope, paper_problem, table  # noqa: E402
from multidof_chain import DuffingChain, random_chain  # noqa: E402

from fptmpc import engine  # noqa: E402


def chain_problem(d: int, N: int) -> engine.HorizonProblem:
    plant = DuffingChain(d, kc=20.0, m=0.9, k=90.0, l=0.4, b=0.7)
    t = DT * np.arange(3, N + 1)
    xn = 0.4 * np.sin(5.0 * t[:, None] + np.arange(d)[None, :])
    return engine.HorizonProblem(model=plant, cost=COST, dt=DT, x_init=np.zeros((2, d)),
                                 x_nominal=xn)


def problem(d: int, N: int) -> engine.HorizonProblem:
    return paper_problem(N) if d == 1 else chain_problem(d, N)


def per_iteration(prob: engine.HorizonProblem, k: int, repeat: int) -> float:
    s1 = engine.HorizonSolver(prob, "fpt", iterations=k)
    s2 = engine.HorizonSolver(prob, "fpt", iterations=2 * k)
    return (best_time(s2.solve, repeat, clock=time.thread_time)
            - best_time(s1.solve, repeat, clock=time.thread_time)) / k


def newton_time(prob: engine.HorizonProblem, repeat: int) -> tuple[float, str]:
    s = engine.HorizonSolver(prob, "newton", u_ini=0.5)
    res = s.solve()
    return best_time(s.solve, repeat, clock=time.thread_time), \
        f"{res.message}, {res.iterations} it"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--horizons", type=int, default=25)
    ap.add_argument("--only", choices=("scaling", "ipopt"), default=None,
                    help="run one of the two parts")
    args = ap.parse_args()
    print(f"# bench_multidof {datetime.date.today()}  load average "
          f"{os.getloadavg()[0]:.1f}\n")
    if args.only != "ipopt":
        scaling(args)
    if args.only != "scaling":
        against_ipopt(args)


def scaling(args: argparse.Namespace) -> None:
    rows = []
    fits = {}
    for N, k in ((6, 200), (1000, 10)):
        it_t, nt_t = [], []
        for d in (1, 2, 3, 6):
            prob = problem(d, N)
            ti = per_iteration(prob, k, args.repeat)
            tn, what = newton_time(prob, args.repeat)
            rows.append([str(N), str(d), str(prob.size), fmt_t(ti), fmt_t(tn), what])
            if d > 1:
                it_t.append(ti)
                nt_t.append(tn)
        fits[N] = (loglog_slope([2, 3, 6], it_t), loglog_slope([2, 3, 6], nt_t))
    print(table(["N", "d", "unknowns", "fpt per iteration", "newton solve", "newton"], rows))
    print()
    print(table(["N", "p (fpt iteration ∝ d^p)", "p (newton solve ∝ d^p)"],
                [[str(N), f"{a:.2f}", f"{b:.2f}"] for N, (a, b) in fits.items()]))
    print()


def cpu_times(s: engine.HorizonSolver, repeat: int) -> float:
    """Best-of-``repeat`` CPU time [s] of this thread for the solver call alone, from the
    start HorizonSolver.solve uses: the newton kernel, or IPOPT's solve (without building
    its NLP and without the engine's re-evaluation of IPOPT's iterates afterwards)."""
    prob = s.prob
    best = np.inf
    for _ in range(repeat):
        z = prob.initial_guess(s._u_ini)
        if s._ipopt is not None:
            t0 = time.thread_time()
            s._ipopt.solve(z, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt)
        else:
            t0 = time.thread_time()
            prob._k.solve(s._code, z, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th,
                          prob.dt, s._opts, s._hist, s._ws, s._wb, s._wm, s._info)
        best = min(best, time.thread_time() - t0)
    return best


def against_ipopt(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(2020)
    ratios, wall_ratios, rows = [], [], []
    for h in range(args.horizons):
        N = int(rng.integers(6, 31))
        plant = random_chain(rng, 2)
        xn = 0.3 * np.sin(5.0 * DT * np.arange(3, N + 1)[:, None] + rng.uniform(0, 6, 2))
        prob = engine.HorizonProblem(model=plant, cost=engine.TamedPowerCost(alpha_x=2.0),
                                     dt=DT, x_init=rng.normal(size=(2, 2)) * 0.1,
                                     x_nominal=xn)
        sn = engine.HorizonSolver(prob, "newton", u_ini=0.5)
        si = engine.HorizonSolver(prob, "ipopt", u_ini=0.5)
        rn, ri = sn.solve(), si.solve()
        wn = min([rn.time_s] + [sn.solve().time_s for _ in range(args.repeat - 1)])
        wi = min([ri.time_s] + [si.solve().time_s for _ in range(args.repeat - 1)])
        tn, ti = cpu_times(sn, args.repeat), cpu_times(si, args.repeat)
        same = (rn.converged and ri.converged
                and np.max(np.abs(rn.z - ri.z)) <= 1e-7 * max(1.0, np.abs(ri.z).max()))
        ratios.append(ti / tn)
        wall_ratios.append(wi / wn)
        rows.append([str(h), str(N), f"{rn.message} ({rn.iterations})",
                     f"{ri.message} ({ri.iterations})", "yes" if same else "no", fmt_t(tn),
                     fmt_t(ti), f"{ti / tn:.0f}", f"{wi / wn:.0f}"])
    print(table(["#", "N", "newton", "ipopt", "same z", "newton CPU", "ipopt CPU",
                 "ipopt/newton CPU", "ipopt/newton wall"], rows))
    print(f"\nmedian ipopt/newton CPU time per horizon: {np.median(ratios):.1f}× "
          f"(min {min(ratios):.1f}×, max {max(ratios):.0f}×); wall-clock "
          f"{np.median(wall_ratios):.1f}×")


if __name__ == "__main__":
    main()
