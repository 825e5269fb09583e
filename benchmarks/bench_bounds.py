"""Bounds benchmark (issue 22): the bounded horizon NLP per horizon and per iteration.

1. Per horizon, the paper-like horizon (benchmarks/bench_common.paper_problem) at N = 6 and
   N = 1000: newton (the interior point once bounds are present) against IPOPT with native
   bounds, unbounded, with inactive bounds (a box around the unbounded plan) and with active
   bounds (|u| ≤ half the unbounded plan's peak); times through the reusable
   ``HorizonSolver.solve`` (best of --repeat runs of ≥ 50 ms each), IPOPT without its
   iteration history (the callback off, ``history=False``) as well as through
   HorizonSolver.
2. The fixed-point iteration's cost per iteration with and without bounds (the projection
   of each step): fpt and fpt-scaled at N = 6 and N = 1000, tol = 0, the difference of k
   and 2k iterations over k.
3. Projection or barrier for the fixed-point iteration (docs/bounds.md §4): on the paper
   horizon N = 8 with |u| ≤ half the unbounded plan's peak, λ_max((J + Σ)²) of a log barrier
   (Σ = μ/max(s, μ)² on the bounded entries, at the interior point's solution) against
   λ_max(J²) — the factor the safe A_opt would shrink by — and what 100 iterations of each
   fixed-point method reach with the projection.

One thread; the load average is printed (shared machine).  Run:

    python benchmarks/bench_bounds.py [--repeat 5]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402

import numpy as np  # noqa: E402
from bench_common import COST, DT, MODEL, best_time, fmt_t, paper_problem, table  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine.ipopt import ipopt_for  # noqa: E402


def _boxed(N: int, kind: str) -> engine.HorizonProblem:
    p = paper_problem(N)
    if kind == "none":
        return p
    free = engine.solve_horizon(p, "newton")
    peak = float(np.abs(free.u).max())
    if kind == "inactive":
        span = float(np.ptp(free.x)) + 0.1
        bounds = dict(u_min=-2.0 * peak, u_max=2.0 * peak, x_min=free.x.min() - span,
                      x_max=free.x.max() + span)
    else:
        bounds = dict(u_min=-0.5 * peak, u_max=0.5 * peak)
    return engine.HorizonProblem(model=MODEL, cost=COST, dt=DT, x_init=(0.0, 0.0),
                                 x_nominal=p.x_nominal, **bounds)


def per_horizon(repeat: int) -> str:
    rows = []
    for N in (6, 1000):
        for kind in ("none", "inactive", "active"):
            p = _boxed(N, kind)
            nw = engine.HorizonSolver(p, "newton")
            s = nw.solve()
            t_nw = best_time(nw.solve, repeat)
            ip = engine.HorizonSolver(p, "ipopt")
            si = ip.solve()
            t_ip = best_time(ip.solve, repeat)
            raw = ipopt_for(type(p.model).derivs, p._th.shape[0], p.N, float(p._cp[0]),
                            1e-10, 100, history=False)
            z0 = p.initial_guess()
            box = (p.lo, p.hi) if p.has_bounds else ()
            t_raw = best_time(lambda raw=raw, z0=z0, box=box, p=p: raw.solve(
                z0, p.x1, p.x2, p.x_nominal, p._cp, p._th, p.dt, *box), repeat)
            dz = float(np.abs(s.z[0::3] - si.z[0::3]).max())
            rows.append([str(N), kind, str(s.bounds_active), s.message, str(s.iterations),
                         fmt_t(t_nw), si.message, str(si.iterations), fmt_t(t_ip),
                         fmt_t(t_raw), f"{t_ip / t_nw:.0f}×", f"{t_raw / t_nw:.0f}×",
                         f"{dz:.1e}"])
    return table(["N", "bounds", "active", "newton", "its", "time", "ipopt", "its",
                  "time (HorizonSolver)", "time (no history)", "ipopt/newton",
                  "no-history/newton", "max|Δx|"], rows)


def per_iteration(repeat: int) -> str:
    rows = []
    for N in (6, 1000):
        for method in ("fpt", "fpt-scaled"):
            out = []
            for kind in ("none", "active"):
                p = _boxed(N, kind)
                k = 200
                a = engine.HorizonSolver(p, method, iterations=k)
                b = engine.HorizonSolver(p, method, iterations=2 * k)
                ta, tb = best_time(a.solve, repeat), best_time(b.solve, repeat)
                out.append((tb - ta) / k)
            rows.append([str(N), method, fmt_t(out[0]), fmt_t(out[1]),
                         f"{out[1] / out[0]:.2f}"])
    return table(["N", "method", "per iteration, no bounds", "with active bounds",
                  "ratio"], rows)


def barrier_vs_projection() -> str:
    from fptmpc.engine.bounds import active_bounds

    free = _boxed(8, "none")
    prob = _boxed(8, "active")
    z = engine.solve_horizon(prob, "newton").z
    J = prob.jacobian(z)
    lam0 = float(np.linalg.eigvalsh(J @ J).max())
    lines = [f"λ_max(J²) at the bounded solution: {lam0:.3g}", ""]
    rows = []
    for mu in (1e-1, 1e-2, 1e-3, 1e-4):
        sig = np.zeros_like(z)
        for s in (prob.hi - z, z - prob.lo):
            fin = np.isfinite(s)
            sig[fin] += mu / np.maximum(s[fin], mu) ** 2
        lb = float(np.linalg.eigvalsh((J + np.diag(sig)) @ (J + np.diag(sig))).max())
        rows.append([f"{mu:.0e}", f"{lb:.3g}", f"{lb / lam0:.3g}×"])
    lines.append(table(["μ", "λ_max((J+Σ)²)", "safe A_opt shrinks"], rows))
    rows = []
    for m in ("fpt", "anderson", "fpt-scaled", "fpt-newton"):
        s = engine.solve_horizon(prob, m, iterations=100)
        s2 = engine.solve_horizon(free, m, iterations=100)
        g = prob.gradient(s.z)
        act = active_bounds(s.z, prob.lo, prob.hi)
        rows.append([m, f"{s.grad_norm[0]:.3g} → {s.grad_norm[-1]:.3g}",
                     f"{np.linalg.norm(g[act == 0]):.3g}", f"{np.linalg.norm(g[act != 0]):.3g}",
                     str(s.bounds_active), f"{s.u.max():.3f} (bound {prob.u_max:.3f})",
                     f"{s2.grad_norm[-1]:.3g}"])
    lines += ["", table(["method", "‖∇Φ‖ (bounded, projected)", "free entries",
                         "active entries", "at a bound", "max u", "‖∇Φ‖ unbounded"], rows)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"# bench_bounds {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
          f"{platform.processor() or platform.machine()}, load {os.getloadavg()[0]:.1f}")
    print("\n## per horizon: newton (interior point) vs IPOPT\n")
    print(per_horizon(args.repeat))
    print("\n## fixed-point cost per iteration, with and without bounds (projection)\n")
    print(per_iteration(args.repeat))
    print("\n## projection or barrier for the fixed-point iteration (N = 8)\n")
    print(barrier_vs_projection())
    print(f"\nload {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
