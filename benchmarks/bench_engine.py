"""Engine benchmarks (issues 2 and 10): per-horizon solve times as ratios measured in one run.

1. numba ``fpt`` (100 iterations, N = 6; fixed and safe A_opt) vs the plain-NumPy
   iteration :meth:`engine.reference.DuffingReference.fpt` (same fixed A_opt), after
   checking that both reach the same z.
2. numba ``newton`` vs CasADi + IPOPT (exact Hessian, MUMPS; fptmpc.engine.ipopt, built
   once, no iteration callback) and scipy SLSQP on the same NLP and start (x = nominal,
   u = 10, λ = 0), on the paper horizon at N = 6 and N = 1000; costs and residuals of all
   three are compared.  Then on ≥ 20 random paper-like horizons
   (fptmpc.engine.random_horizons) at N = 6 and N = 100: the median per-horizon ratio
   IPOPT / Newton through the reusable ``HorizonSolver`` and through plain
   ``solve_horizon`` (which validates, allocates and wraps on every call).
3. Scaling of the fpt iteration and of the Newton solve with N (log-log fitted exponent),
   the fpt iteration's streamed bytes per second against an ``np.copyto`` bandwidth, and
   ``jtj_eigenvalues`` (banded, O(N²)) vs ``extreme_jtj_eigenvalues`` (inertia bisection, O(N)).

Engine solvers are timed by calling the plant's jitted ``solve`` kernel with a
``HorizonSolver``'s buffers (:class:`KernelRun`; z reset by ``np.copyto`` before every
call, included in the time), or through ``HorizonSolver.solve`` / ``solve_horizon``
where that is what is measured.  Every time is the best of ``--repeat`` runs, each run
looping enough calls to last ≥ 50 ms; the process is on one thread (numba, OpenMP,
OpenBLAS, MKL threads = 1, set before numpy is imported).

Run:  python benchmarks/bench_engine.py [--quick] [--repeat 5] [--big]
(``--quick``: small sizes and 2 repeats, a smoke run; ``--big``: also N = 10⁶ for Newton).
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
import scipy  # noqa: E402
from bench_common import (  # noqa: E402
    COST,
    DT,
    MODEL,
    best_time,
    fmt_t,
    loglog_slope,
    paper_problem,
    table,
)
from scipy.optimize import minimize  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine import solver_kernels as sk  # noqa: E402
from fptmpc.engine.horizon import BANDWIDTH, HorizonProblem  # noqa: E402
from fptmpc.engine.ipopt import ipopt_for  # noqa: E402
from fptmpc.engine.random_horizons import random_horizons  # noqa: E402
from fptmpc.engine.reference import DuffingReference  # noqa: E402
from fptmpc.engine.status import SolverStatus  # noqa: E402

U_INI = 10.0


# --------------------------------------------------------------------------- helpers





class KernelRun:
    """The plant's jitted ``solve`` kernel for one method on one problem, called with a
    :class:`engine.HorizonSolver`'s preallocated options and buffers (what
    ``HorizonSolver.solve`` runs, without the re-targeting and the result wrapping)."""

    def __init__(self, prob: HorizonProblem, method: str, **options) -> None:
        self.prob = prob
        self.solver = engine.HorizonSolver(prob, method, **options)
        self.args = (prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt)
        self.z0 = prob.initial_guess(U_INI)

    @property
    def z(self) -> np.ndarray:
        return self.solver._z

    @property
    def hist(self) -> np.ndarray:
        return self.solver._hist

    def __call__(self) -> tuple[int, int]:
        s = self.solver
        np.copyto(s._z, self.z0)
        return s._sk.solve(s._code, s._z, *self.args, s._opts, s._hist, s._ws, s._wb,
                           s._wm, s._info)

    def is_minimum(self) -> bool:
        n = self.prob.n
        info = self.solver._info
        return (info[sk.I_NPOS], info[sk.I_NNEG], info[sk.I_NSMALL]) == (2 * n, n, 0)


def FptRun(prob: HorizonProblem, iterations: int, A_opt: float | str) -> KernelRun:
    """The paper's fpt with a fixed or the safe A_opt (status, iterations) per call."""
    return KernelRun(prob, "fpt", iterations=iterations, A_opt=A_opt)


def NewtonRun(prob: HorizonProblem, max_iter: int = 100, tol: float = 1e-10) -> KernelRun:
    """Newton-KKT with its default globalisation."""
    return KernelRun(prob, "newton", max_iter=max_iter, tol=tol)


def residuals(prob: HorizonProblem, x: np.ndarray, u: np.ndarray,
              lam: np.ndarray | None) -> tuple[float, float, float]:
    """(cost, max |g_i|, ‖∇Φ‖ or NaN without multipliers) of a plan, by the engine."""
    z = prob.pack(x, u, np.zeros(prob.n) if lam is None else lam)
    gn = float(np.linalg.norm(prob.gradient(z))) if lam is not None else math.nan
    return prob.cost_value(z), float(np.abs(prob.constraints(z)).max()), gn


# --------------------------------------------------------------------------- 1. fpt vs NumPy
def bench_fpt_numpy(repeat: int) -> str:
    N, iters = 6, 100
    prob = paper_problem(N)
    safe = engine.solve_horizon(prob, method="fpt", iterations=iters, A_opt="safe")
    A_fixed = safe.A_opt  # the value the safe rule settles on, then held fixed
    run_fixed = FptRun(prob, iters, A_fixed)
    run_safe = FptRun(prob, iters, "safe")
    st = run_fixed()
    z_nb, h_nb = run_fixed.z.copy(), run_fixed.hist.copy()
    if st[0] != SolverStatus.MAX_ITER or st[1] != iters:
        raise RuntimeError(f"fpt fixed A_opt stopped early: {st}")
    c = COST
    ref = DuffingReference(MODEL.params["m"], MODEL.params["k"], MODEL.params["l"],
                           MODEL.params["b"], c.A_x, c.alpha_x, c.A_u, c.alpha_u, c.B_x, c.B_u,
                           c.M, c.w, DT, prob.x1, prob.x2, prob.x_nominal)
    X0 = np.concatenate((prob.x_nominal, np.full(prob.n, U_INI), np.zeros(prob.n)))
    X_ref, h_ref = ref.fpt(X0, iters, A_fixed)
    dz = float(np.abs(ref.to_interleaved(X_ref) - z_nb).max())
    dh = float(np.abs(h_ref - h_nb).max())
    if not dz < 1e-9:
        raise RuntimeError(f"numba and NumPy fpt disagree: max |Δz| = {dz:.3e}")
    t_ref = best_time(lambda: ref.fpt(X0, iters, A_fixed), repeat)
    t_fix = best_time(run_fixed, repeat)
    t_safe = best_time(run_safe, repeat)
    rows = [
        ["NumPy reference (DuffingReference.fpt), fixed A_opt", fmt_t(t_ref), "1"],
        ["numba fpt kernel, fixed A_opt", fmt_t(t_fix), f"**{t_ref / t_fix:.0f}×**"],
        ["numba fpt kernel, safe A_opt (+ power iteration)", fmt_t(t_safe),
         f"**{t_ref / t_safe:.0f}×**"],
    ]
    out = [f"N = {N}, {iters} iterations, fixed A_opt = {A_fixed:.6g} (the safe rule's value on "
           f"this horizon); same z: max |Δz| = {dz:.1e}, max |Δ‖∇Φ‖| over the history = "
           f"{dh:.1e}; ‖∇Φ‖: {h_nb[0]:.4f} → {h_nb[-1]:.4f}.", "",
           table(["per-horizon solve", "time", "speed-up vs NumPy"], rows)]
    return "\n".join(out)


# --------------------------------------------------------------------------- 2. newton vs IPOPT
def casadi_solver(prob: HorizonProblem):
    """IPOPT (fptmpc.engine.ipopt: CasADi nlpsol, built once, no iteration callback) on the
    same NLP; ``solve()`` returns an :class:`fptmpc.engine.ipopt.IpoptResult`."""
    ip = ipopt_for(type(prob.model).derivs, prob._th.shape[0], prob.N, float(prob._cp[0]),
                   1e-10, 3000, history=False)
    z0 = prob.initial_guess(U_INI)
    return lambda: ip.solve(z0, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt)


class SlsqpProblem:
    """scipy SLSQP on the same NLP (w interleaved), with the engine kernels for f, ∇f, g, ∂g."""

    def __init__(self, prob: HorizonProblem) -> None:
        self.prob = prob
        self.k = prob._k
        n, n3 = prob.n, prob.size
        self.z = np.zeros(n3)
        self.cg = np.empty(n3)
        self.gout = np.empty(n)
        self.band = np.empty((BANDWIDTH + 1, n3))
        self.grad = np.empty(n3)
        rows, cols, bd, bc = [], [], [], []
        for i in range(n):
            r = 3 * i + 2
            for c in range(max(0, r - BANDWIDTH), min(n3, r + BANDWIDTH + 1)):
                if c % 3 == 2:
                    continue
                rows.append(i)
                cols.append(2 * (c // 3) + c % 3)
                bd.append(abs(r - c))
                bc.append(min(r, c))
        self.idx = (np.array(rows), np.array(cols), np.array(bd), np.array(bc))
        self.jac = np.zeros((n, 2 * n))

    def _z(self, w: np.ndarray) -> np.ndarray:
        self.z[0::3] = w[0::2]
        self.z[1::3] = w[1::2]
        return self.z

    def fun(self, w):
        p = self.prob
        return self.k.objective(self._z(w), p.x1, p.x2, p.x_nominal, p._cp, p._th, p.dt)[0]

    def jac_f(self, w):
        self.k.cost_gradient(self._z(w), self.prob.x_nominal, self.prob._cp, self.cg)
        out = np.empty(w.shape[0])
        out[0::2], out[1::2] = self.cg[0::3], self.cg[1::3]
        return out

    def cons(self, w):
        p = self.prob
        self.k.constraints(self._z(w), p.x1, p.x2, p.x_nominal, p._th, p.dt, self.gout)
        return self.gout.copy()

    def jac_g(self, w):
        p = self.prob
        self.k.evaluate(self._z(w), p.x1, p.x2, p.x_nominal, p._cp, p._th, p.dt, self.grad,
                           self.band, True)
        rows, cols, bd, bc = self.idx
        self.jac[rows, cols] = self.band[bd, bc]  # λ rows of J = ∂g/∂(x, u)
        return self.jac.copy()

    def solve(self, maxiter: int):
        p = self.prob
        w0 = np.empty(2 * p.n)
        w0[0::2], w0[1::2] = p.x_nominal, U_INI
        return minimize(self.fun, w0, jac=self.jac_f, method="SLSQP",
                        constraints=[{"type": "eq", "fun": self.cons, "jac": self.jac_g}],
                        options={"maxiter": maxiter, "ftol": 1e-12})


def bench_newton_vs(sizes: list[int], repeat: int, slsqp_cap: dict[int, int]) -> str:
    rows, notes = [], []
    for N in sizes:
        prob = paper_problem(N)
        nr = NewtonRun(prob)
        st, its = nr()
        if st != SolverStatus.CONVERGED or not nr.is_minimum():
            notes.append(f"N = {N}: engine newton status {st} after {its} iterations")
        zn = nr.z.copy()
        t_nw = best_time(nr, repeat)
        c_nw = residuals(prob, zn[0::3], zn[1::3], zn[2::3])

        solver = casadi_solver(prob)
        res = solver()
        ip_status, ip_iter = res.return_status, res.iterations
        walls = []

        def ipopt_call(solver=solver, walls=walls):
            walls.append(solver().t_wall)

        t_ip = best_time(ipopt_call, repeat)
        t_ip_wall = min(walls)
        w = np.column_stack((res.z[0::3], res.z[1::3])).ravel()
        c_ip = residuals(prob, res.z[0::3], res.z[1::3], res.z[2::3])

        sq = SlsqpProblem(prob)
        cap = slsqp_cap[N]
        t0 = time.perf_counter()
        r_sq = sq.solve(cap)
        t_sq1 = time.perf_counter() - t0
        t_sq = t_sq1 if t_sq1 > 2.0 else min(t_sq1, best_time(lambda sq=sq, cap=cap:
                                                            sq.solve(cap), max(1, repeat - 2)))
        c_sq = residuals(prob, r_sq.x[0::2], r_sq.x[1::2], None)

        rows.append([N, "engine newton", f"{its} it, {'min' if nr.is_minimum() else 'NOT min'}",
                     fmt_t(t_nw), "1", f"{c_nw[0]:.10g}", f"{c_nw[1]:.1e}", f"{c_nw[2]:.1e}"])
        rows.append([N, "CasADi+IPOPT (call)", f"{ip_iter} it, {ip_status}", fmt_t(t_ip),
                     f"**{t_ip / t_nw:.1f}×**", f"{c_ip[0]:.10g}", f"{c_ip[1]:.1e}",
                     f"{c_ip[2]:.1e}"])
        rows.append([N, "IPOPT nlpsol call only", "", fmt_t(t_ip_wall),
                     f"**{t_ip_wall / t_nw:.1f}×**", "", "", ""])
        rows.append([N, f"scipy SLSQP (maxiter {cap}, ftol 1e-12)",
                     f"{r_sq.nit} it, {r_sq.message}", fmt_t(t_sq), f"{t_sq / t_nw:.0f}×",
                     f"{c_sq[0]:.10g}", f"{c_sq[1]:.1e}", "–"])
        dx_ip = float(np.abs(w - np.column_stack((zn[0::3], zn[1::3])).ravel()).max())
        dx_sq = float(np.abs(r_sq.x - np.column_stack((zn[0::3], zn[1::3])).ravel()).max())
        notes.append(f"N = {N}: max |Δ(x, u)| newton vs IPOPT {dx_ip:.1e}, vs SLSQP {dx_sq:.1e}; "
                     f"cost IPOPT − newton = {c_ip[0] - c_nw[0]:.2e}, SLSQP − newton = "
                     f"{c_sq[0] - c_nw[0]:.2e}")
    hdr = ["N", "solver", "iterations / status", "time per solve", "× newton time", "cost",
           "max |g_i|", "‖∇Φ‖ (engine)"]
    return table(hdr, rows) + "\n\n" + "\n".join(f"- {s}" for s in notes)


def bench_random_newton_vs_ipopt(sizes: list[int], count: int, repeat: int) -> str:
    """Median over ``count`` random paper-like horizons of IPOPT's time / Newton's time."""
    rows, notes = [], []
    for N in sizes:
        sample = random_horizons(count, seed=10 + N, N=(N, N), dt=(1e-3, 1e-2))
        r_solver, r_plain, t_nw, t_sv, t_ip, it_nw, it_ip = [], [], [], [], [], [], []
        failed = 0
        for h in sample:
            prob = h.problem
            kr = NewtonRun(prob)
            kr()
            reusable = engine.HorizonSolver(prob, "newton")
            sol = reusable.solve()
            if not (sol.converged and sol.is_minimum):
                failed += 1
            ip = casadi_solver(prob)
            res = ip()
            t_k = best_time(kr, repeat)
            t_s = best_time(reusable.solve, repeat)
            t_p = best_time(lambda prob=prob: engine.solve_horizon(prob, "newton"), repeat)
            t_i = best_time(ip, repeat)
            t_nw.append(t_k)
            t_sv.append(t_s)
            t_ip.append(t_i)
            r_solver.append(t_i / t_s)
            r_plain.append(t_i / t_p)
            it_nw.append(sol.iterations)
            it_ip.append(res.iterations)
        rows.append([N, count, f"{np.median(it_nw):.0f} / {np.median(it_ip):.0f}",
                     fmt_t(float(np.median(t_nw))), fmt_t(float(np.median(t_sv))),
                     fmt_t(float(np.median(t_ip))),
                     f"**{np.median(r_solver):.1f}×** ({np.min(r_solver):.1f}–"
                     f"{np.max(r_solver):.1f})",
                     f"{np.median(r_plain):.1f}× ({np.min(r_plain):.1f}–{np.max(r_plain):.1f})"])
        notes.append(f"N = {N}: Newton converged to a verified minimum on "
                     f"{count - failed} of {count} horizons")
    hdr = ["N", "horizons", "median iterations newton / IPOPT", "newton kernel",
           "HorizonSolver.solve", "IPOPT call", "IPOPT ÷ HorizonSolver (median, range)",
           "IPOPT ÷ solve_horizon (median, range)"]
    return table(hdr, rows) + "\n\n" + "\n".join(f"- {s}" for s in notes)


# --------------------------------------------------------------------------- 3. scaling
#: doubles streamed per fpt iteration per constraint index (n = N − 2), see bytes_note()
FPT_DOUBLES_PER_N = 142


def bytes_note() -> str:
    return (
        "Bytes per fpt iteration = 142·n doubles (n = N − 2, 3n unknowns), counting each array "
        "pass once (reads + writes, no write-allocate): evaluate zeroes ∇Φ (3n W) and the band "
        "(27n W), then reads z (3n) and x^N (n), updates ∇Φ (3n R + 3n W) and the band "
        "(27n R + 27n W); ‖∇Φ‖ (3n R); J∇Φ = band_matvec reads the band (27n) and ∇Φ (3n) and "
        "writes hv (3n); ‖hv‖ (3n R); z += s·hv (3n R z, 3n R hv, 3n W z).  "
        "Sum 30 + 64 + 3 + 33 + 3 + 9 = 142.  The copy bandwidth counts read + write of the "
        "copied array the same way."
    )


def copy_bandwidth(repeat: int, mbytes: int = 200) -> float:
    """np.copyto bandwidth [B/s] of an mbytes array, counting read + write."""
    src = np.ones(mbytes * 1_000_000 // 8)
    dst = np.empty_like(src)
    t = best_time(lambda: np.copyto(dst, src), repeat, min_time=0.0)
    return 2 * src.nbytes / t


def bench_scaling(fpt_sizes: list[int], newton_sizes: list[int], repeat: int,
                  bw_copy: float) -> str:
    rows = []
    t_fpt, t_nwt, t_nwi = [], [], []
    A_fixed = engine.solve_horizon(paper_problem(6), method="fpt", A_opt="safe").A_opt
    for N in fpt_sizes:
        prob = paper_problem(N)
        iters = max(5, min(100, int(2e6 // N)))
        run = FptRun(prob, iters, A_fixed)
        st = run()
        if st[0] != SolverStatus.MAX_ITER or st[1] != iters:
            raise RuntimeError(f"fpt at N = {N} stopped early: {st}")
        t = best_time(run, repeat if N < 10**6 else max(2, repeat - 2)) / (iters + 1)
        t_fpt.append(t)
        bw = FPT_DOUBLES_PER_N * 8 * prob.n / t
        row = [f"{N:.0e}".replace("e+0", "e"), iters, fmt_t(t), f"{t / N * 1e9:.1f} ns",
               f"{bw / 1e9:.2f} GB/s", f"{bw / bw_copy:.2f}"]
        if N in newton_sizes:
            nr = NewtonRun(prob, max_iter=200)
            s, its = nr()
            rep = repeat if N <= 10**4 else (2 if N <= 10**5 else 1)
            tn = best_time(nr, rep, min_time=0.0 if N > 10**4 else 0.05)
            t_nwt.append(tn)
            t_nwi.append(tn / max(its, 1))
            ok = "min" if (s == 0 and nr.is_minimum()) else f"status {s}"
            row += [fmt_t(tn), f"{its} ({ok})", fmt_t(tn / max(its, 1))]
        else:
            row += ["–", "–", "–"]
        rows.append(row)
    hdr = ["N", "fpt iters timed", "fpt time / iteration", "per grid point",
           "streamed bandwidth", "÷ np.copyto bw", "newton solve", "newton iterations",
           "newton time / iteration"]
    nN = [N for N in fpt_sizes if N in newton_sizes]
    fit = (f"Fitted exponent (log-log least squares, t ∝ N^p): fpt iteration p = "
           f"{loglog_slope(fpt_sizes, t_fpt):.3f} (N = {fpt_sizes[0]:.0e} … {fpt_sizes[-1]:.0e}), "
           f"newton solve p = {loglog_slope(nN, t_nwt):.3f}, newton per iteration p = "
           f"{loglog_slope(nN, t_nwi):.3f} (N = {nN[0]:.0e} … {nN[-1]:.0e}).  "
           f"np.copyto of a 200 MB array: {bw_copy / 1e9:.2f} GB/s (read + write).  "
           f"fpt uses fixed A_opt = {A_fixed:.6g}.")
    return table(hdr, rows) + "\n\n" + fit + "\n\n" + bytes_note()


def bench_spectrum(sizes: list[int], extreme_only: list[int], repeat: int) -> str:
    rows = []
    tf, te = [], []
    for N in sizes:
        prob = paper_problem(N)
        z = engine.solve_horizon(prob, method="newton").z
        rep = max(1, repeat - 2) if N >= 1000 else repeat
        t_full = best_time(lambda prob=prob, z=z: engine.jtj_eigenvalues(prob, z), rep,
                           min_time=0.0 if N >= 1000 else 0.05)
        t_ext = best_time(lambda prob=prob, z=z: engine.extreme_jtj_eigenvalues(prob, z), rep,
                          min_time=0.0 if N >= 1000 else 0.05)
        ev = engine.jtj_eigenvalues(prob, z)
        lo, hi = engine.extreme_jtj_eigenvalues(prob, z)
        tf.append(t_full)
        te.append(t_ext)
        rows.append([N, 3 * (N - 2), fmt_t(t_full), fmt_t(t_ext), f"{t_full / t_ext:.2f}",
                     f"{abs(lo / ev[0] - 1):.1e}", f"{abs(hi / ev[-1] - 1):.1e}"])
    te_big = []
    for N in extreme_only:
        prob = paper_problem(N)
        z = engine.solve_horizon(prob, method="newton").z
        t_ext = best_time(lambda prob=prob, z=z: engine.extreme_jtj_eigenvalues(prob, z), 1,
                          min_time=0.0)
        te_big.append(t_ext)
        rows.append([N, 3 * (N - 2), "–", fmt_t(t_ext), "–", "–", "–"])
    hdr = ["N", "unknowns", "jtj_eigenvalues (all)", "extreme_jtj_eigenvalues", "ratio",
           "rel. diff λ_min", "rel. diff λ_max"]
    all_n = sizes + extreme_only
    fit = (f"Fitted exponents: jtj_eigenvalues p = {loglog_slope(sizes, tf):.2f} "
           f"(N = {sizes[0]} … {sizes[-1]}), extreme_jtj_eigenvalues p = "
           f"{loglog_slope(all_n, te + te_big):.2f} (N = {all_n[0]} … {all_n[-1]}); at the "
           "Newton solution z; the smallest sizes use the dense path below 240 unknowns; "
           "extremes by bisection to rtol = 1e-10 on |eig J|.")
    return table(hdr, rows) + "\n\n" + fit


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, 2 repeats (smoke run)")
    ap.add_argument("--repeat", type=int, default=5, help="best of this many runs (default 5)")
    ap.add_argument("--big", action="store_true", help="also time Newton at N = 1e6")
    a = ap.parse_args(argv)
    repeat = 2 if a.quick else a.repeat
    if repeat < 1:
        raise SystemExit("--repeat: must be >= 1")
    rand_sizes, rand_count = [6, 100], (5 if a.quick else 25)
    if a.quick:
        nlp_sizes, caps = [6, 100], {6: 100, 100: 100}
        fpt_sizes, newton_sizes = [100, 1000, 10000], [100, 1000, 10000]
        spec_sizes, spec_big = [100, 300], [1000]
    else:
        nlp_sizes, caps = [6, 1000], {6: 100, 1000: 30}
        fpt_sizes = [100, 1000, 10_000, 100_000, 1_000_000]
        newton_sizes = [100, 1000, 10_000, 100_000] + ([1_000_000] if a.big else [])
        spec_sizes, spec_big = [100, 300, 1000, 3000], [10_000, 100_000]
    t_start = time.perf_counter()
    # JIT warm-up of every kernel used below
    warm = paper_problem(6)
    for meth in ("fpt", "newton"):
        engine.solve_horizon(warm, method=meth)
    FptRun(warm, 3, -0.04)()
    NewtonRun(warm)()
    load = "load average (1, 5, 15 min) before the run: " + \
        " ".join(f"{v:.2f}" for v in os.getloadavg())
    import casadi

    print("# Engine benchmarks (issues 2 and 10)\n")
    print(f"- date: {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}; "
          f"nproc: {os.cpu_count()}; {platform.processor() or platform.machine()}; "
          f"Python {platform.python_version()}")
    print(f"- numpy {np.__version__}, numba {numba.__version__}, scipy {scipy.__version__}, "
          f"casadi {casadi.__version__}; threads = 1; OPENBLAS_CORETYPE = "
          f"{os.environ.get('OPENBLAS_CORETYPE', '(unset)')}; best of {repeat}")
    print(f"- {load}\n")
    bw_copy = copy_bandwidth(repeat)
    print("## 1. fpt: numba kernel vs plain NumPy (per horizon)\n")
    print(bench_fpt_numpy(repeat), "\n", flush=True)
    print("## 2. newton vs CasADi + IPOPT and scipy SLSQP (same NLP, same start)\n")
    print(bench_newton_vs(nlp_sizes, repeat, caps), "\n", flush=True)
    print("### Random paper-like horizons (Δt_h 1–10 ms, perturbed plant and cost)\n")
    print(bench_random_newton_vs_ipopt(rand_sizes, rand_count, repeat), "\n", flush=True)
    print("## 3. scaling with N\n")
    print(bench_scaling(fpt_sizes, newton_sizes, repeat, bw_copy), "\n", flush=True)
    print("## 4. JᵀJ spectrum: all eigenvalues vs extremes only\n")
    print(bench_spectrum(spec_sizes, spec_big, repeat), "\n")
    print(f"total wall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
