"""Closed-loop benchmark: one paper scenario in the one-kernel loop, warm, on one core.

Times (best of --repeat, all in this run)
  * the default reading (fast-loose-sharp: Δt = 1 ms, Δt_h = 50 ms, T = 10 s, N = 6,
    100 fpt iterations per horizon, JᵀJ eigenvalues every horizon) in run_scenario, split
    by variants (no eigenvalues; one iteration per horizon; the Python input packing);
  * the same loop in Python around the same kernels (closed_loop.simulate: the v0.1
    architecture) and around a plain-NumPy fpt planner (written below), as ratios;
  * the literal one-Δt reading (it diverges: the time is to the divergence);
  * a fresh process to its first result with the kernel cache warm (and, with --cold,
    with empty numba and kernel caches: the first run on a new machine).

Run:  taskset -c 0 python benchmarks/bench_closed_loop.py [--repeat 7] [--cold] [--table]
(pin to one core with ``taskset -c 0``; numba and BLAS threads are set to 1 here).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from fptmpc.engine.closed_loop import (  # noqa: E402
    PlanOutput,
    run_scenario,
    shift_iterate,
    simulate,
)
from fptmpc.engine.config import ScenarioConfig, config_replace  # noqa: E402
from fptmpc.engine.presets import paper_scenario  # noqa: E402
from fptmpc.engine.status import solved  # noqa: E402


# --------------------------------------------------------------------------- reference solver
def _h_derivs(e: np.ndarray, A: float, alpha: float, M: float, w: float, tamed: bool):
    """(h', h'') of h(e) = ln(1 + M(|e|/A)^α) (or (|e|/A)^α), sign softened as tanh(e/w)."""
    s = np.tanh(e / w)
    z = s * e / A
    zp = np.where(z > 0, z, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        za1 = np.where(z > 0, zp ** (alpha - 1.0), 0.0)
        za2 = np.where(z > 0, zp ** (alpha - 2.0), 0.0)
    if tamed:
        D = 1.0 + M * zp**alpha
        c1 = M * alpha / A
        d1 = c1 * s * za1 / D
        d2 = (M * alpha * (alpha - 1.0) / A**2) * s * s * za2 / D - c1**2 * s * s * za1**2 / D**2
    else:
        d1 = (alpha / A) * s * za1
        d2 = (alpha * (alpha - 1.0) / A**2) * s * s * za2
    return d1, d2


class NumpyReferencePlanner:
    """Plain-NumPy fpt horizon solver for the Duffing generator model (docs/method.md §2.5–§3.1).

    Dense ∇Φ and J per iteration, h = J ∇Φ, paper eq. (44) step with φ = g·tanh,
    safe A_opt = −κ/(φ'(ξ*) λ_max(JᵀJ)) with the largest λ_max seen along the iteration
    (as engine.solvers), eig(JᵀJ) = eig(J)².
    """

    def __init__(self, cfg: ScenarioConfig, timings: dict[str, float]) -> None:
        from fptmpc.engine.phi import phi_fixed_point

        if cfg.generator.kind != "duffing" or cfg.solver.method != "fpt":
            raise ValueError("the reference planner covers the Duffing model with method fpt")
        self.cfg = cfg
        g = cfg.generator.params
        self.m, self.k, self.l, self.b = g["m"], g["k"], g["l"], g["b"]
        self.dt = cfg.dt_h
        self.n = cfg.N - 2
        self.gain = cfg.solver.phi_gain
        self.xi, self.dphi = phi_fixed_point("tanh", self.gain)
        self.timings = timings
        timings.setdefault("solver", 0.0)
        timings.setdefault("eigenvalues", 0.0)
        n = self.n
        self.ix = 3 * np.arange(n)
        self.iu = self.ix + 1
        self.il = self.ix + 2

    def shifted(self, z: np.ndarray, intervals: int) -> np.ndarray:
        return shift_iterate(z, intervals)

    def _grid(self, z, x1, x2):
        return np.concatenate(([x1, x2], z[self.ix]))

    def gradient_jacobian(self, z, x1, x2, xn):
        c = self.cfg.cost
        m, k, l, b, dt, n = self.m, self.k, self.l, self.b, self.dt, self.n
        X = self._grid(z, x1, x2)
        u, lam = z[self.iu], z[self.il]
        xa, xb, xc = X[:n], X[1:n + 1], X[2:]
        v = (xb - xa) / dt
        f = (-k * xa - l * xa**3 - b * v + u) / m
        g = dt * dt * f - (xc - 2.0 * xb + xa)
        fx = (-k - 3.0 * l * xa**2) / m
        fv = -b / m
        ga = dt * dt * fx - dt * fv - 1.0
        gb = dt * fv + 2.0
        gu = dt * dt / m
        tamed = c.kind == "tamed"
        wq = np.full(n, c.B_x)
        wq[-1] += c.B_terminal
        hq1, hq2 = _h_derivs(xn - xc, c.A_x, c.alpha_x, c.M, c.w, tamed)
        hu1, hu2 = _h_derivs(u, c.A_u, c.alpha_u, c.M, c.w, tamed)
        gX = np.zeros(n + 2)
        gX[:n] += lam * ga
        gX[1:n + 1] += lam * gb
        gX[2:] -= lam
        grad = np.empty(3 * n)
        grad[self.ix] = gX[2:] - wq * hq1
        grad[self.iu] = c.B_u * hu1 + lam * gu
        grad[self.il] = g
        J = np.zeros((3 * n, 3 * n))
        # grid point p (0-based in X) -> z index 3(p−2) for p >= 2
        J[self.ix, self.ix] = wq * hq2
        fxx = -6.0 * l * xa / m
        for kk in range(n):
            if kk >= 2:
                J[3 * (kk - 2), 3 * (kk - 2)] += lam[kk] * dt * dt * fxx[kk]
                J[self.il[kk], 3 * (kk - 2)] = J[3 * (kk - 2), self.il[kk]] = ga[kk]
            if kk >= 1:
                J[self.il[kk], 3 * (kk - 1)] = J[3 * (kk - 1), self.il[kk]] = gb
            J[self.il[kk], self.ix[kk]] = J[self.ix[kk], self.il[kk]] = -1.0
        J[self.iu, self.iu] = c.B_u * hu2
        J[self.il, self.iu] = gu
        J[self.iu, self.il] = gu
        return grad, J, g

    def plan(self, x1, x2, xn, z0):
        t0 = time.perf_counter()
        s = self.cfg.solver
        n = self.n
        if z0 is None:
            z = np.empty(3 * n)
            z[self.ix], z[self.iu], z[self.il] = xn, s.u_ini, 0.0
        else:
            z = z0.copy()
        grad, J, g = self.gradient_jacobian(z, x1, x2, xn)
        A, lam_seen = s.A_opt, 0.0
        hist = [float(np.linalg.norm(grad))]
        for _ in range(s.iterations):
            if s.A_opt_mode == "safe":  # λ_max(JᵀJ) along the iteration, never relaxed
                lam_seen = max(lam_seen, float(np.max(np.linalg.eigvalsh(J) ** 2)))
                A = -s.kappa / (self.dphi * lam_seen)
            h = J @ grad
            nh = float(np.linalg.norm(h))
            if nh < 1e-300:
                hist.append(hist[-1])
                continue
            z = z + (self.gain * math.tanh(A * nh + self.xi) - self.xi) * h / nh
            grad, J, g = self.gradient_jacobian(z, x1, x2, xn)
            hist.append(float(np.linalg.norm(grad)))
        t1 = time.perf_counter()
        eig = np.sort(np.linalg.eigvalsh(J) ** 2) if self.cfg.eigenvalues else None
        self.timings["solver"] += t1 - t0
        self.timings["eigenvalues"] += time.perf_counter() - t1
        return PlanOutput(x=z[self.ix].copy(), u=z[self.iu].copy(), lam=z[self.il].copy(), z=z,
                          grad_norm=np.array(hist), status=0, iterations=s.iterations,
                          g_norm=float(np.linalg.norm(g)), eigenvalues=eig)


def run_reference(cfg: ScenarioConfig):
    """The closed loop of engine.closed_loop with the NumPy reference planner."""
    timings: dict[str, float] = {}
    res = simulate(cfg, NumpyReferencePlanner(cfg, timings), timings)
    return res, timings


# --------------------------------------------------------------------------- timing
def _best(fn, repeat: int):
    best, best_out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        el = time.perf_counter() - t0
        if el < best:
            best, best_out = el, out
    return best, best_out


def _inputs_time(cfg: ScenarioConfig, repeat: int) -> float:
    from fptmpc.engine.closed_loop import loop_inputs

    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(20):
            loop_inputs(cfg)
        best = min(best, (time.perf_counter() - t0) / 20)
    return best


_PROBE = """
import time
t0 = time.perf_counter()
from fptmpc.engine.closed_loop import compile_kernels, run_scenario
from fptmpc.engine.presets import paper_scenario
cfg = paper_scenario({name!r})
t1 = time.perf_counter()
rep = compile_kernels([cfg])
t2 = time.perf_counter()
res = run_scenario(cfg)
t3 = time.perf_counter()
print(f"{{t1 - t0}} {{t2 - t1}} {{t3 - t2}} {{rep.compiled}} {{rep.loaded}} {{res.status}}")
"""


def cold_start(name: str, cold: bool) -> tuple[float, list[str]]:
    """(process wall time, [import s, compile/load s, scenario s, compiled, loaded, status]) of
    a fresh process that runs one paper scenario; ``cold``: with empty numba and kernel
    caches (a fresh machine), else with the caches this run already filled."""
    import subprocess
    import sys
    import tempfile

    env = dict(os.environ)
    tmp = tempfile.mkdtemp(prefix="fptmpc-cold-")
    if cold:
        env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "numba")
        env["FPTMPC_CACHE_DIR"] = os.path.join(tmp, "kernels")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _PROBE.format(name=name)], env=env,
                         capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return wall, out.stdout.split()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fast-loose-sharp")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--reference-repeat", type=int, default=2)
    ap.add_argument("--cold", action="store_true",
                    help="also time a fresh process with an empty cache (compiles everything)")
    ap.add_argument("--table", action="store_true",
                    help="also print the metrics and run time of all 8 paper scenarios")
    args = ap.parse_args(argv)
    cfg = paper_scenario(args.scenario)
    literal = config_replace(cfg, {"dt_h": cfg.dt, "chaining": "block"})
    noeig = config_replace(cfg, {"eigenvalues": False})
    one_it = config_replace(noeig, {"solver.iterations": 1})
    for c in (cfg, literal, noeig, one_it):  # compile or load once, outside the timings
        run_scenario(config_replace(c, {"T": c.dt_h * 2}))

    t_eng, res = _best(lambda: run_scenario(cfg), args.repeat)
    t_noeig, _ = _best(lambda: run_scenario(noeig), args.repeat)
    t_it1, _ = _best(lambda: run_scenario(one_it), args.repeat)
    t_in = _inputs_time(cfg, args.repeat)
    t_lit, res_lit = _best(lambda: run_scenario(literal), args.repeat)
    t_py, res_py = _best(lambda: simulate(cfg), max(2, args.repeat // 2))
    t_ref, (res_ref, _) = _best(lambda: run_reference(cfg), args.reference_repeat)

    H = res.arrays["t_horizon"].shape[0]
    iters = H * cfg.solver.iterations
    print(f"scenario {args.scenario}: S = {cfg.n_steps} steps, H = {H} horizons, N = {cfg.N}, "
          f"{cfg.solver.iterations} fpt iterations per horizon, eigenvalues every horizon; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"one-kernel scenario     : {t_eng * 1e3:8.2f} ms  status {res.status}")
    print(f"  split (by variants)   : inputs {t_in * 1e3:.2f} ms, eigenvalues "
          f"{(t_eng - t_noeig) * 1e3:.2f} ms, solver iterations 2..{cfg.solver.iterations} "
          f"{(t_noeig - t_it1) * 1e3:.2f} ms ({(t_noeig - t_it1) / (iters - H) * 1e9:.0f} ns "
          f"each), controller + first iteration + rest {(t_it1 - t_in) * 1e3:.2f} ms")
    same = all(np.array_equal(res.arrays[k], res_py.arrays[k], equal_nan=True)
               for k in res.arrays)
    print(f"Python loop, same kernels (v0.1 architecture): {t_py * 1e3:8.2f} ms  -> "
          f"{t_py / t_eng:.2f}x the one-kernel time; identical arrays: {same}")
    print(f"NumPy reference loop    : {t_ref * 1e3:8.1f} ms  -> {t_ref / t_eng:.0f}x")
    H_lit = int(np.sum(solved(res_lit.arrays["solver_status"])))
    print(f"one-Δt reading          : {t_lit * 1e3:8.2f} ms  status {res_lit.status} at step "
          f"{res_lit.diverged_step} of {literal.n_steps} ({t_lit / H_lit * 1e6:.1f} µs per "
          f"horizon over {H_lit} horizons)")
    wall, parts = cold_start(args.scenario, cold=False)
    print(f"fresh process, warm cache: {wall:.2f} s wall to the first result (import "
          f"{float(parts[0]):.2f} s, load kernels {float(parts[1]):.2f} s [compiled {parts[3]}, "
          f"loaded {parts[4]}], scenario {float(parts[2]) * 1e3:.0f} ms)")
    if args.cold:
        wall, parts = cold_start(args.scenario, cold=True)
        print(f"fresh process, cold cache: {wall:.2f} s wall (import {float(parts[0]):.2f} s, "
              f"compile {float(parts[1]):.2f} s [compiled {parts[3]}], scenario "
              f"{float(parts[2]) * 1e3:.0f} ms)")
    if args.table:
        _table()


def _table() -> None:
    from fptmpc.engine.presets import PAPER_SCENARIOS

    keys = ("rms_realized_nominal", "rms_optimized_nominal", "rms_realized_optimized",
            "max_abs_realized_nominal", "max_abs_force", "final_grad_norm_median",
            "constraint_residual_max")
    print("| scenario | status | " + " | ".join(keys) + " | run time [ms] |")
    print("|---" * (len(keys) + 3) + "|")
    for name in PAPER_SCENARIOS:
        cfg = paper_scenario(name)
        t, res = _best(lambda cfg=cfg: run_scenario(cfg), 3)
        vals = " | ".join(f"{res.metrics[k]:.4g}" for k in keys)
        print(f"| {name} | {res.status} | {vals} | {t * 1e3:.0f} |")


if __name__ == "__main__":
    main()
