"""IPOPT in the loop against a plain CasADi/IPOPT ``nlpsol`` call on the same NLP, and
IPOPT on random two-link-arm horizons against newton (issue 23 item 4, issue 20).

    python benchmarks/bench_ipopt_loop.py [--T 2.0] [--rounds 9] [--arm 25]

Part 1: the paper's N = 6 scenario fast-loose-sharp with ``solver.method = "ipopt"`` for T
seconds, run by ``run_scenario`` (the whole loop: planning, tracking, recording) with the
‖∇Φ‖ history on (default: an iteration callback per IPOPT iterate) and off; and, on the same
horizons (the realized starts x_1, x_2 and nominals the loop planned from), one plain
``nlpsol`` call each (:func:`plain_calls`: built in CasADi from the same symbolic NLP with the
options a user sets for it, called as ``solver(x0=w0, p=p, lbg=0, ubg=0)`` with arguments
prepared beforehand, results not read).  The three alternate in one process, each taking each
place in turn; per-horizon medians of wall and CPU (process) time.

Part 2: ``--arm`` random arm horizons (N 5-11), IPOPT (history off) and newton per horizon.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine.closed_loop import nominal_trajectory  # noqa: E402
from fptmpc.engine.config import config_replace  # noqa: E402
from fptmpc.engine.ipopt import _CASADI_COST_INDEX, IpoptHorizon  # noqa: E402


def _loop(cfg) -> tuple[float, float, object]:
    """Wall and CPU seconds of one ``run_scenario(cfg)`` and its result."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = engine.run_scenario(cfg)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert res.status == "ok", res.reason
    return wall, cpu, res


def plain_calls(cfg, res) -> tuple[object, list[dict]]:
    """A plain CasADi ``nlpsol`` for the NLP of ``cfg``'s horizons, and its keyword
    arguments for each horizon of ``res`` (the same start x = nominal, u = u_ini, and the
    same parameters the loop planned with).  The NLP is the symbolic one fptmpc builds
    (same expressions); the options are the ones a user sets for it: print off, IPOPT's
    tol and max_iter of the scenario, no λ_p (NaN at the start), bounds not relaxed."""
    ca = __import__("casadi")
    gen = engine.Duffing(**dict(cfg.generator.params))
    prob = engine.HorizonProblem(model=gen, cost=engine.cost_from_config(cfg.cost),
                                 dt=cfg.dt_h, x_init=(0.0, 0.0),
                                 x_nominal=np.zeros(cfg.N - 2))
    ref = IpoptHorizon(type(gen).derivs, gen.theta.shape[0], cfg.N, float(prob._cp[0]),
                       cfg.solver.ipopt_tol, cfg.solver.ipopt_max_iter, history=False)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": cfg.solver.ipopt_tol, "ipopt.max_iter": cfg.solver.ipopt_max_iter,
            "calc_lam_p": False, "ipopt.bound_relax_factor": 0.0}
    solver = ca.nlpsol("plain", "ipopt", ref._nlp, opts)
    n = cfg.N - 2
    calls = []
    xp = res.arrays["x_plan"]
    t_h = res.arrays["t_horizon"]
    for h in range(xp.shape[0]):
        xn = nominal_trajectory(cfg.nominal, t_h[h] + cfg.dt_h * np.arange(2, cfg.N))
        p = np.concatenate([[xp[h, 0], xp[h, 1], cfg.dt_h], xn, gen.theta,
                            prob._cp[_CASADI_COST_INDEX]])
        w0 = np.empty(2 * n)
        w0[0::2], w0[1::2] = xn, cfg.solver.u_ini
        calls.append({"x0": w0, "p": p, "lbg": 0.0, "ubg": 0.0})
    return solver, calls


def _plain(solver, calls) -> tuple[float, float]:
    """Wall and CPU seconds per horizon of one plain ``solver(**args)`` per horizon."""
    t0, c0 = time.perf_counter(), time.process_time()
    for args in calls:
        solver(**args)
    return ((time.perf_counter() - t0) / len(calls),
            (time.process_time() - c0) / len(calls))


def part1(T: float, rounds: int) -> None:
    base = config_replace(engine.paper_scenario("fast-loose-sharp"),
                          {"T": T, "solver.method": "ipopt"})
    off = config_replace(base, {"solver.ipopt_history": False})
    _loop(config_replace(base, {"T": 0.2}))  # build CasADi and the kernels first
    _loop(config_replace(off, {"T": 0.2}))
    _, _, res = _loop(base)
    H = res.arrays["x_plan"].shape[0]
    solver, calls = plain_calls(base, res)
    _plain(solver, calls)
    names = ("loop, history on", "loop, history off", "plain nlpsol")
    wall: dict[str, list[float]] = {k: [] for k in names}
    cpu: dict[str, list[float]] = {k: [] for k in names}
    for r in range(rounds):
        for k in names[r % 3:] + names[:r % 3]:  # each takes each place in turn
            if k == "plain nlpsol":
                w, c = _plain(solver, calls)
            else:
                w, c, out = _loop(base if k == "loop, history on" else off)
                assert (out.arrays["x_plan"] == res.arrays["x_plan"]).all()
                w, c = w / H, c / H
            wall[k].append(w)
            cpu[k].append(c)
    pw, pc = statistics.median(wall["plain nlpsol"]), statistics.median(cpu["plain nlpsol"])
    print(f"fast-loose-sharp, N = {base.N}, ipopt, T = {T} s ({H} horizons), medians of "
          f"{rounds} rounds (the three in turn), load {os.getloadavg()[0]:.2f}")
    print("| what | wall ms per horizon | / plain | CPU ms per horizon | / plain |")
    print("|---|---:|---:|---:|---:|")
    for k in names:
        mw, mc = statistics.median(wall[k]), statistics.median(cpu[k])
        print(f"| {k} | {mw * 1e3:.2f} | {mw / pw:.2f} | {mc * 1e3:.2f} | {mc / pc:.2f} |")


def part2(count: int) -> None:
    rng = np.random.default_rng(5)
    ti, tn, its = [], [], []
    for _ in range(count):
        N = int(rng.integers(5, 12))
        arm = engine.TwoLinkArm(m1=rng.uniform(0.8, 1.2), m2=rng.uniform(0.8, 1.2),
                                b1=rng.uniform(0.05, 0.2), lc2=rng.uniform(0.4, 0.6))
        cost = engine.TamedPowerCost(A_x=0.05, A_u=[50.0, 20.0], B_x=rng.uniform(1, 10))
        q1 = rng.uniform(-0.5, 0.5, 2)
        q2 = q1 + 0.05 * rng.normal(size=2) * 0.2
        xn = q1 + 0.3 * np.sin(np.outer(0.05 * np.arange(3, N + 1), [2.0, 3.0]))
        prob = engine.HorizonProblem(model=arm, cost=cost, dt=0.05, x_init=(q1, q2),
                                     x_nominal=xn)
        ri = engine.HorizonSolver(prob, "ipopt", history=False).solve()
        rn = engine.HorizonSolver(prob, "newton").solve()
        ti.append(ri.time_s)
        tn.append(rn.time_s)
        its.append(ri.iterations)
    ratio = np.array(ti) / np.array(tn)
    print(f"{count} random arm horizons (N 5-11): IPOPT median {np.median(ti) * 1e3:.1f} ms "
          f"({int(np.median(its))} iterations), newton median {np.median(tn) * 1e3:.2f} ms, "
          f"median ratio IPOPT/newton {np.median(ratio):.0f}x, load "
          f"{os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--arm", type=int, default=25)
    args = ap.parse_args()
    part1(args.T, args.rounds)
    if args.arm:
        part2(args.arm)


if __name__ == "__main__":
    main()
