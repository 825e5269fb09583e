"""Solver benchmarks (issue 12): every method on one horizon, in the loop, and its scaling.

1. Per horizon, the paper's horizon (Duffing of Table 1, tamed loose/sharp cost,
   Δt_h = 50 ms, x^N = 0.4 sin 5t, the paper's start) at N = 6 and N = 1000: iterations and
   time to ‖∇Φ‖ < 1e-8 for fpt, anderson, fpt-scaled, fpt-newton, newton and ipopt (the
   fixed-point methods with tol = 1e-8 and a budget; where they do not get there, the
   final ‖∇Φ‖ and what their contraction certificate predicts).  Times through the
   reusable ``HorizonSolver.solve`` (best of --repeat runs of ≥ 50 ms each).
2. Per scenario: ``run_scenario`` of the preset fast-loose-sharp (T = 10 s, 200 horizons)
   with each method (fpt 100 and 1,000 iterations; the others as in the solver study
   studies/solvers.toml), eigenvalues off, best of --repeat-loop runs; ipopt runs in the
   Python reference loop.
3. Time per iteration of fpt, fpt-scaled and fpt-newton at N = 10² … 10⁵ (tol = 0, the
   difference of k and 2k iterations over k) and the fitted exponent p of t ∝ N^p.
4. Robustness on random paper-like horizons (fptmpc.engine.random_horizons): Newton and
   IPOPT with their default budgets (100 iterations) on N 6–100, Δt_h 1–10 ms (issue 10),
   and every fixed-point method with 100 iterations and tol = 1e-8 on N 6–40, Δt_h 1–50 ms
   (issue 12): how many reach ‖∇Φ‖ < 1e-9 (resp. 1e-8, recomputed) at a verified minimum,
   the iteration counts, and the status of the others.

One thread (numba/BLAS threads = 1, set before numpy is imported); the load average is
printed, since this machine is shared.  Run:

    python benchmarks/bench_solvers.py [--quick] [--repeat 5] [--repeat-loop 3]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
from bench_common import (  # noqa: E402
    best_time,
    fmt_t,
    loglog_slope,
    paper_problem,
    table,
)

from fptmpc import engine  # noqa: E402
from fptmpc.engine.closed_loop import run_scenario  # noqa: E402
from fptmpc.engine.config import config_replace  # noqa: E402
from fptmpc.engine.presets import paper_scenario  # noqa: E402
from fptmpc.engine.random_horizons import random_horizons  # noqa: E402
from fptmpc.engine.status import SolverStatus, solved  # noqa: E402

TOL = 1e-8
#: (label, method, options) of the per-horizon table
METHODS = [
    ("fpt", "fpt", {}),
    ("anderson", "anderson", {}),
    ("fpt-scaled", "fpt-scaled", {}),
    ("fpt-newton", "fpt-newton", {}),
    ("newton", "newton", {}),
    ("ipopt", "ipopt", {}),
]
#: (label, solver.* changes) of the per-scenario table (studies/solvers.toml's methods)
LOOP_METHODS = [
    ("fpt (100)", {}),
    ("fpt (1000)", {"solver.iterations": 1000}),
    ("anderson (100)", {"solver.method": "anderson"}),
    ("fpt-scaled (100)", {"solver.method": "fpt-scaled"}),
    ("fpt-newton (tol 1e-10)", {"solver.method": "fpt-newton", "solver.tol": 1e-10}),
    ("newton", {"solver.method": "newton"}),
    ("ipopt", {"solver.method": "ipopt"}),
]







# --------------------------------------------------------------------------- 1. per horizon
def bench_per_horizon(sizes: list[int], budgets: dict[int, int], repeat: int) -> str:
    rows = []
    for N in sizes:
        prob = paper_problem(N)
        for label, method, extra in METHODS:
            if method in ("newton", "ipopt"):
                opts = dict(tol=1e-10, max_iter=500)
            else:
                opts = dict(tol=TOL, iterations=budgets[N], **extra)
            solver = engine.HorizonSolver(prob, method, **opts)
            sol = solver.solve()
            residual = float(np.linalg.norm(prob.gradient(sol.z)))
            reached = residual < TOL
            # iterations to ‖∇Φ‖ < 1e-8 along the history (newton/ipopt run to 1e-10)
            below = np.flatnonzero(sol.grad_norm < TOL)
            its = int(below[0]) if below.size else None
            t = best_time(solver.solve, repeat if sol.time_s < 0.5 else 1,
                          min_time=0.05 if sol.time_s < 0.5 else 0.0)
            note = ""
            if method in engine.solvers.FIXED_POINT_METHODS:
                cert = engine.HorizonSolver(prob, method, certificate=True,
                                            iterations=budgets[N], tol=TOL, **extra).solve()
                note = (f"certificate at the end: factor {cert.contraction:.10f}, "
                        f"{cert.iterations_to_tol:.3g} more iterations to 1e-8")
            if method == "ipopt":
                note = sol.detail
            minimum = {True: "min", False: "NOT min", None: "–"}[sol.is_minimum]
            rows.append([N, label, its if reached and its is not None else
                         f"not in {sol.iterations}", f"{residual:.2e}", minimum, fmt_t(t),
                         fmt_t(t / max(sol.iterations, 1)), f"{sol.objective:.10g}", note])
    hdr = ["N", "method", "iterations to ‖∇Φ‖ < 1e-8", "final ‖∇Φ‖ (recomputed)", "minimum",
           "time per solve", "time per iteration", "cost", "note"]
    return table(hdr, rows)


# --------------------------------------------------------------------------- 2. per scenario
def bench_loop(repeat: int, T: float) -> str:
    base = config_replace(paper_scenario("fast-loose-sharp"), {"T": T, "eigenvalues": False})
    rows = []
    ref_t = None
    for label, changes in LOOP_METHODS:
        cfg = config_replace(base, changes)
        run_scenario(config_replace(cfg, {"T": 2 * cfg.dt_h}))  # compile / build outside
        best = math.inf
        res = None
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = run_scenario(cfg)
            best = min(best, time.perf_counter() - t0)
        ref_t = best if ref_t is None else ref_t
        st = res.arrays["solver_status"]
        its = res.arrays["solver_iterations"][solved(st)]
        conv = int(np.sum(st == SolverStatus.CONVERGED))
        rows.append([label, res.status, fmt_t(best), f"{best / ref_t:.1f}",
                     fmt_t(best / st.shape[0]), f"{np.median(its):.0f}",
                     f"{conv} / {int(np.sum(solved(st)))}",
                     f"{res.metrics['final_grad_norm_median']:.2e}",
                     f"{res.metrics['rms_realized_nominal']:.4g}"])
    hdr = ["method", "status", "scenario time", "÷ fpt (100)", "per horizon",
           "median iterations", "horizons converged", "median final ‖∇Φ‖",
           "RMS realized − nominal [m]"]
    return table(hdr, rows)


# --------------------------------------------------------------------------- 3. scaling
def bench_scaling(sizes: list[int], repeat: int) -> str:
    """Time per iteration as (t(2k) − t(k))/k: the start's fixed work (the safe A's 60
    power steps and first-step check, the Jacobi scale) cancels."""
    rows = []
    times: dict[str, list[float]] = {"fpt": [], "fpt-scaled": [], "fpt-newton": []}
    for N in sizes:
        prob = paper_problem(N)
        k = max(3, min(50, int(2e5 // N)))
        row = [f"{N:.0e}".replace("e+0", "e"), f"{k} and {2 * k}"]
        for method in times:
            t = []
            for iters in (k, 2 * k):
                solver = engine.HorizonSolver(prob, method, iterations=iters)
                sol = solver.solve()
                assert sol.iterations == iters, (method, N, sol.message)
                t.append(best_time(solver.solve, repeat if N <= 10**4 else 2,
                                   min_time=0.05 if N <= 10**4 else 0.0))
            per = (t[1] - t[0]) / k
            times[method].append(per)
            row += [fmt_t(per), f"{per / N * 1e9:.0f} ns"]
        rows.append(row)
    hdr = ["N", "iterations timed"]
    for method in times:
        hdr += [f"{method} / iteration", "per grid point"]
    fit = "; ".join(f"{m}: p = {loglog_slope(sizes, t):.3f}" for m, t in times.items())
    return (table(hdr, rows) + f"\n\nFitted exponent of the time per iteration (log-log "
            f"least squares, t ∝ N^p, N = {sizes[0]:.0e} … {sizes[-1]:.0e}): {fit}.")


# --------------------------------------------------------------------------- 4. robustness
def _robust_rows(sample, methods, opts, target) -> list[list[str]]:
    rows = []
    for method in methods:
        good, its, other = 0, [], {}
        for h in sample:
            prob = h.problem
            sol = engine.solve_horizon(prob, method, **opts[method])
            if sol.converged and sol.is_minimum and \
                    np.linalg.norm(prob.gradient(sol.z)) < target:
                good += 1
                its.append(sol.iterations)
            else:
                key = sol.message if sol.message != "converged" else "converged, above target"
                other[key] = other.get(key, 0) + 1
        n = len(sample)
        rows.append([method, f"{good} / {n} ({100 * good / n:.1f} %)",
                     f"{np.median(its):.0f}" if its else "–",
                     f"{np.percentile(its, 90):.0f}" if its else "–",
                     f"{max(its)}" if its else "–",
                     ", ".join(f"{k}: {v}" for k, v in sorted(other.items())) or "–"])
    return rows


def bench_robustness(n10: int, n12: int) -> str:
    hdr = ["method", "verified minimum below target", "median iterations", "90th pct",
           "max", "the others (status: count)"]
    s10 = random_horizons(n10, seed=1010, N=(6, 100), dt=(1e-3, 1e-2))
    opt10 = {"newton": {}, "ipopt": {}}
    t10 = table(hdr, _robust_rows(s10, ("newton", "ipopt"), opt10, 1e-9))
    s12 = random_horizons(n12, seed=1212, N=(6, 40), dt=(1e-3, 5e-2))
    fixed = {"iterations": 100, "tol": TOL}
    methods12 = ("fpt", "anderson", "fpt-scaled", "fpt-newton", "newton", "ipopt")
    opt12 = {m: (fixed if m in engine.solvers.FIXED_POINT_METHODS else {}) for m in methods12}
    t12 = table(hdr, _robust_rows(s12, methods12, opt12, TOL))
    return (f"Issue 10 sample: {n10} horizons, N 6–100, Δt_h 1–10 ms, target ‖∇Φ‖ < 1e-9 "
            f"(default budgets: 100 iterations).\n\n{t10}\n\nIssue 12 sample: {n12} "
            f"horizons, N 6–40, Δt_h 1–50 ms, 100 iterations, target ‖∇Φ‖ < 1e-8.\n\n{t12}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, 2 repeats (smoke run)")
    ap.add_argument("--repeat", type=int, default=5, help="best of this many runs (default 5)")
    ap.add_argument("--repeat-loop", type=int, default=3,
                    help="best of this many scenario runs (default 3)")
    a = ap.parse_args(argv)
    repeat = 2 if a.quick else a.repeat
    if repeat < 1 or a.repeat_loop < 1:
        raise SystemExit("--repeat, --repeat-loop: must be >= 1")
    if a.quick:
        sizes, budgets, T = [6, 100], {6: 2000, 100: 500}, 1.0
        scaling = [100, 1000, 10_000]
    else:
        sizes, budgets, T = [6, 1000], {6: 100_000, 1000: 10_000}, 10.0
        scaling = [100, 1000, 10_000, 100_000]
    t_start = time.perf_counter()
    warm = paper_problem(6)
    for _, method, _ in METHODS:
        engine.solve_horizon(warm, method)
    import casadi

    print("# Solver benchmarks (issue 12)\n")
    print(f"- date: {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}; "
          f"nproc: {os.cpu_count()}; {platform.processor() or platform.machine()}; "
          f"Python {platform.python_version()}")
    print(f"- numpy {np.__version__}, numba {numba.__version__}, casadi {casadi.__version__}; "
          f"threads = 1; best of {repeat} (scenarios: best of {a.repeat_loop})")
    print("- load average (1, 5, 15 min) before the run: "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()) + "\n")
    print("## 1. One horizon: iterations and time to ‖∇Φ‖ < 1e-8\n")
    print(bench_per_horizon(sizes, budgets, repeat), "\n", flush=True)
    print(f"## 2. One scenario (fast-loose-sharp, T = {T:g} s, eigenvalues off)\n")
    print(bench_loop(a.repeat_loop, T), "\n", flush=True)
    print("## 3. Time per iteration against N\n")
    print(bench_scaling(scaling, repeat), "\n", flush=True)
    print("## 4. Robustness on random paper-like horizons (the paper's start)\n")
    print(bench_robustness(*((40, 40) if a.quick else (1000, 500))), "\n")
    print("- load average after the run: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"\ntotal wall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
