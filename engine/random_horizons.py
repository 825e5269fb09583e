"""Random paper-like horizon problems: the test bed of the solvers' robustness claims.

Each sample perturbs the paper's Traj.-Generator model (Table 1: m = 0.9, k = 90,
l = 0.4, b = 0.7) and its tamed cost (A_x in [0.04, 0.12], α_x in [2, 6], effort cost
A_u, α_u, B_u and the taming M near the paper's values), draws the horizon grid step
Δt_h log-uniformly from a range, N uniformly from a range, a measured start (x_1, x_2)
near the nominal 0.4 sin 5t at a random phase, and keeps the paper's solver start
(x = nominal, u = 10 N, λ = 0; ``HorizonProblem.initial_guess``).  Tests and benchmarks
draw from the same generator with a fixed seed, so a claim such as "Newton converges
on 99 % of random horizons" names its sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fptmpc.engine.costs import TamedPowerCost
from fptmpc.engine.horizon import HorizonProblem
from fptmpc.engine.models import Duffing

__all__ = ["RandomHorizon", "random_horizon", "random_horizons", "bounded_random_horizon",
           "bounded_random_horizons"]


@dataclass
class RandomHorizon:
    """One sample: the problem and the values it was drawn with."""

    problem: HorizonProblem
    N: int
    dt: float
    plant: dict[str, float]
    cost: dict[str, float]
    bounds: dict[str, float] | None = None


def random_horizon(rng: np.random.Generator, N: tuple[int, int] = (6, 100),
                   dt: tuple[float, float] = (1e-3, 1e-2)) -> RandomHorizon:
    """One random paper-like horizon with N in [N[0], N[1]] and Δt_h in [dt[0], dt[1]] s."""
    plant = dict(m=0.9 * rng.uniform(0.7, 1.3), k=90.0 * rng.uniform(0.7, 1.3),
                 l=0.4 * rng.uniform(0.5, 1.5), b=0.7 * rng.uniform(0.5, 1.5))
    cost = dict(A_x=rng.uniform(0.04, 0.12), alpha_x=rng.uniform(2.0, 6.0),
                A_u=rng.uniform(0.7, 1.3), alpha_u=rng.uniform(2.5, 3.5),
                B_u=rng.uniform(0.5, 2.0), M=0.01 * rng.uniform(0.5, 2.0))
    n_pts = int(rng.integers(N[0], N[1] + 1))
    step = float(np.exp(rng.uniform(np.log(dt[0]), np.log(dt[1]))))
    t0 = rng.uniform(0.0, 2.0 * np.pi / 5.0)
    nominal = 0.4 * np.sin(5.0 * (t0 + step * np.arange(2, n_pts)))
    q = 0.4 * np.sin(5.0 * t0) + rng.normal(0.0, 0.02)
    qd = 2.0 * np.cos(5.0 * t0) + rng.normal(0.0, 0.2)
    prob = HorizonProblem(model=Duffing(**plant), cost=TamedPowerCost(**cost), dt=step,
                          x_init=(q, q + step * qd), x_nominal=nominal)
    return RandomHorizon(problem=prob, N=n_pts, dt=step, plant=plant, cost=cost)


def random_horizons(count: int, seed: int = 0, N: tuple[int, int] = (6, 100),
                    dt: tuple[float, float] = (1e-3, 1e-2)) -> list[RandomHorizon]:
    """``count`` samples of :func:`random_horizon` from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return [random_horizon(rng, N, dt) for _ in range(count)]


def bounded_random_horizon(rng: np.random.Generator, N: tuple[int, int] = (6, 30),
                           dt: tuple[float, float] = (0.02, 0.06)) -> RandomHorizon:
    """A :func:`random_horizon` with box bounds placed from its unbounded Newton-KKT plan
    (u*, x*), feasible by construction.  u_max and u_min are each, with probability 1/2,
    cut into u*'s range (10–40 % of the range from its end: active) or put outside it by
    20–100 % of the range (inactive).  x is rolled out from (x_1, x_2) under u* clipped
    to those bounds (a feasible plan x_c); x_max is, with probability 1/2, cut into x*'s
    range but never below max x_c (plus 2 % of the range), else put outside both; x_min
    likewise.  Δt_h defaults to the paper's scale (20–60 ms), where u moves x."""
    from fptmpc.engine.solvers import solve_horizon

    h = random_horizon(rng, N, dt)
    p = h.problem
    free = solve_horizon(p, "newton")
    u, x = free.u, free.x
    span_u = max(float(np.ptp(u)), 1e-3 * max(1.0, float(np.abs(u).max())))
    u_max = float(u.max()) - (rng.uniform(0.1, 0.4) if rng.random() < 0.5
                              else -rng.uniform(0.2, 1.0)) * span_u
    u_min = float(u.min()) + (rng.uniform(0.1, 0.4) if rng.random() < 0.5
                              else -rng.uniform(0.2, 1.0)) * span_u
    if not u_min < u_max - 0.05 * span_u:
        u_min = u_max - 0.2 * span_u
    uc = np.clip(u, u_min, u_max)
    grid = [p.x1, p.x2]
    for i in range(p.n):  # the constraint g_i = 0 solved for x_{i+2}
        xa, xb = grid[i], grid[i + 1]
        f = p.model.derivs(xa, (xb - xa) / p.dt, uc[i], p.model.theta)[0]
        grid.append(p.dt * p.dt * f + 2.0 * xb - xa)
    xc = np.asarray(grid)
    span_x = max(float(np.ptp(np.concatenate((x, xc)))), 1e-3)
    x_max = float(x.max()) - (rng.uniform(0.1, 0.4) if rng.random() < 0.5
                              else -rng.uniform(0.2, 1.0)) * span_x
    x_min = float(x.min()) + (rng.uniform(0.1, 0.4) if rng.random() < 0.5
                              else -rng.uniform(0.2, 1.0)) * span_x
    x_max = max(x_max, float(xc.max()) + 0.02 * span_x)
    x_min = min(x_min, float(xc.min()) - 0.02 * span_x)
    bounds = {"u_min": u_min, "u_max": u_max, "x_min": x_min, "x_max": x_max}
    prob = HorizonProblem(model=p.model, cost=p.cost, dt=p.dt, x_init=(p.x1, p.x2),
                          x_nominal=p.x_nominal, **bounds)
    return RandomHorizon(problem=prob, N=h.N, dt=h.dt, plant=h.plant, cost=h.cost,
                         bounds=bounds)


def bounded_random_horizons(count: int, seed: int = 0, N: tuple[int, int] = (6, 30),
                            dt: tuple[float, float] = (0.02, 0.06)) -> list[RandomHorizon]:
    """``count`` samples of :func:`bounded_random_horizon` from ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return [bounded_random_horizon(rng, N, dt) for _ in range(count)]
