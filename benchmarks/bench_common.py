"""Helpers shared by the benchmark scripts: the paper-like horizon, timing, formatting."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from fptmpc import engine
from fptmpc.engine.horizon import HorizonProblem

#: the horizon grid step [s] and the Traj.-Generator model and cost of the paper setting
DT = 0.05
MODEL = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
COST = engine.TamedPowerCost(A_x=0.1, alpha_x=6.0)  # A_u = 1, α_u = 3, M = 0.01, w = 1e-6


def paper_problem(N: int) -> HorizonProblem:
    """Paper-like horizon of N grid points: x^N_j = 0.4 sin(5 Δt j), j = 3..N, x_1 = x_2 = 0."""
    xn = 0.4 * np.sin(5.0 * DT * np.arange(3, N + 1))
    return HorizonProblem(model=MODEL, cost=COST, dt=DT, x_init=(0.0, 0.0), x_nominal=xn)


def best_time(fn: Callable[[], object], repeat: int, min_time: float = 0.05,
              clock: Callable[[], float] = time.perf_counter) -> float:
    """Best-of-``repeat`` seconds per call of fn; each run loops ≥ min_time seconds of
    ``clock`` (the wall clock; ``time.thread_time`` counts this thread's CPU time only)."""
    t0 = clock()
    fn()
    t1 = clock() - t0
    loops = max(1, math.ceil(min_time / max(t1, 1e-9)))
    best = math.inf
    for _ in range(repeat):
        t0 = clock()
        for _ in range(loops):
            fn()
        best = min(best, (clock() - t0) / loops)
    return best


def best_scenario_time(cfg, repeat: int) -> float:
    """Best wall time [s] of ``repeat`` calls of ``run_scenario(cfg)`` (warm it first)."""
    from fptmpc.engine.closed_loop import run_scenario

    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_scenario(cfg)
        best = min(best, time.perf_counter() - t0)
    return best


def fmt_t(t: float) -> str:
    """Time with a unit."""
    if t < 1e-3:
        return f"{t * 1e6:.1f} µs"
    if t < 1.0:
        return f"{t * 1e3:.2f} ms"
    return f"{t:.2f} s"


def table(header: list[str], rows: list[list[str]]) -> str:
    """Markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def loglog_slope(N: list[int], t: list[float]) -> float:
    """Least-squares exponent p of t ∝ N^p."""
    return float(np.polyfit(np.log(np.asarray(N, float)), np.log(np.asarray(t, float)), 1)[0])
