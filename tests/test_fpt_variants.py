"""The preconditioned fixed-point iterations (issue 12, item 1): fpt-scaled, fpt-newton.

Checked against Newton's point by recomputed residuals and an independent inertia test,
their contraction certificates against the observed rate on a linear problem, and the
scenario kernel against the Python reference loop for each.
"""

import math

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.closed_loop import run_scenario, simulate
from fptmpc.engine.config import config_replace
from fptmpc.engine.presets import paper_scenario
from fptmpc.engine.random_horizons import random_horizons
from fptmpc.engine.result import METRIC_NAMES
from fptmpc.engine.status import solved as horizons_solved


def dense_is_minimum(prob, z):
    ev = np.linalg.eigvalsh(prob.jacobian(z))
    return int(np.sum(ev < 0)) == prob.n and bool(np.all(np.abs(ev) > 1e-12 * abs(ev).max()))


def random_qp(rng):
    """A random small horizon whose minimum is unique: linear plant (Duffing with l = 0)
    and quadratic costs (power cost, α = 2), so the NLP is a convex QP."""
    m, k, b = 0.9 * rng.uniform(0.7, 1.3), 90 * rng.uniform(0.7, 1.3), 0.7 * rng.uniform(0.5, 1.5)
    N = int(rng.integers(6, 9))
    dt = float(np.exp(rng.uniform(np.log(0.01), np.log(0.05))))
    cost = engine.PowerCost(A_x=rng.uniform(0.05, 0.1), alpha_x=2.0, A_u=rng.uniform(1, 10),
                            alpha_u=2.0, w=1e-12)
    t0 = rng.uniform(0, 1)
    q = 0.4 * np.sin(5 * t0)
    return engine.HorizonProblem(model=engine.Duffing(m=m, k=k, l=0.0, b=b), cost=cost, dt=dt,
                                 x_init=(q, q + dt * 2 * np.cos(5 * t0)),
                                 x_nominal=0.4 * np.sin(5 * (t0 + dt * np.arange(2, N))))


def linear_problem(dt=1.0, A=1.0):
    """A linear map for the certificate: ∇Φ is affine in z (linear plant, quadratic cost),
    scaled (Δt = 1 s, unit widths) so that even the plain fpt's slowest mode shows within a
    few thousand iterations."""
    cost = engine.PowerCost(A_x=A, alpha_x=2.0, A_u=A, alpha_u=2.0, w=1e-12)
    xn = 0.4 * np.sin(5 * dt * np.arange(3, 7)) + 0.3
    return engine.HorizonProblem(model=engine.Duffing(m=1.0, k=1.0, l=0.0, b=0.5), cost=cost,
                                 dt=dt, x_init=(0.05, 0.1), x_nominal=xn)


def test_fpt_newton_converges_to_newtons_point_on_small_random_qps():
    rng = np.random.default_rng(4)
    for _ in range(20):
        prob = random_qp(rng)
        ref = engine.solve_horizon(prob, "newton", tol=1e-12)
        sol = engine.solve_horizon(prob, "fpt-newton", tol=1e-11, iterations=100)
        assert sol.converged and np.linalg.norm(prob.gradient(sol.z)) < 1e-11
        for part in ("x", "u", "lam"):
            np.testing.assert_allclose(getattr(sol, part), getattr(ref, part), atol=1e-8,
                                       rtol=0, err_msg=part)
        assert sol.is_minimum and dense_is_minimum(prob, sol.z)


def random_well_conditioned(rng):
    """A random small nonlinear horizon (Duffing with l > 0, tamed cost with α = 2) on a
    coarse grid (Δt 0.7–1.2 s) with unit cost widths: J's condition number is ~10², where
    a first-order method converges in a test's time (on paper-like horizons fpt-scaled's
    certificate predicts 10⁵–10⁹ iterations; docs/solvers.md)."""
    N = int(rng.integers(6, 9))
    dt = rng.uniform(0.7, 1.2)
    A = rng.uniform(0.8, 1.5)
    cost = engine.TamedPowerCost(A_x=A, alpha_x=2.0, A_u=A, alpha_u=2.0, M=rng.uniform(0.5, 2))
    t0 = rng.uniform(0, 1)
    plant = engine.Duffing(m=rng.uniform(0.8, 1.2), k=rng.uniform(0.5, 2), l=rng.uniform(0, 0.5),
                           b=rng.uniform(0.2, 0.8))
    return engine.HorizonProblem(model=plant, cost=cost, dt=dt, x_init=(0.05, 0.1),
                                 x_nominal=0.4 * np.sin(0.5 * (t0 + dt * np.arange(2, N))) + 0.3)


def test_fpt_scaled_converges_to_newtons_point_from_its_neighbourhood():
    """fpt-scaled is first order: from within 1e-3 of the minimum it converges, at the factor
    its certificate predicts, to the point Newton finds."""
    rng = np.random.default_rng(3)
    for _ in range(8):
        prob = random_well_conditioned(rng)
        ref = engine.solve_horizon(prob, "newton", tol=1e-12)
        assert ref.is_minimum
        sol = engine.solve_horizon(prob, "fpt-scaled", z0=ref.z + 1e-3, iterations=20000,
                                   tol=1e-10, certificate=True)
        assert sol.converged and np.linalg.norm(prob.gradient(sol.z)) < 1e-10
        for part in ("x", "u", "lam"):
            np.testing.assert_allclose(getattr(sol, part), getattr(ref, part), atol=1e-8,
                                       rtol=0, err_msg=part)
        assert sol.is_minimum and dense_is_minimum(prob, sol.z)
        assert 0.9 < sol.contraction < 1.0
        assert abs((1.0 - sol.contraction_observed) / (1.0 - sol.contraction) - 1.0) < 0.05


@pytest.mark.slow
def test_at_least_one_variant_meets_the_random_horizon_target():
    """Issue 12: random paper-like horizons (Δt_h 1–50 ms, N 6–40, the paper's start):
    ≥ 90 % reach ‖∇Φ‖ < 1e-8 within 100 iterations, ≥ 90 % of those at a minimum, and the
    others say so by their status."""
    sample = random_horizons(150, seed=12, N=(6, 40), dt=(1e-3, 5e-2))
    reached, minima = 0, 0
    for h in sample:
        prob = h.problem
        sol = engine.solve_horizon(prob, "fpt-newton", iterations=100, tol=1e-8)
        if np.linalg.norm(prob.gradient(sol.z)) < 1e-8:
            assert sol.converged
            reached += 1
            minima += bool(sol.is_minimum) and dense_is_minimum(prob, sol.z)
        else:
            assert not sol.converged and sol.message in ("max_iter", "linesearch_failed",
                                                         "stationary")
            assert sol.is_minimum is None
    assert reached >= 0.9 * len(sample)
    assert minima >= 0.9 * reached


@pytest.mark.parametrize("method, kw, budget", [
    ("fpt", {}, 20000),
    ("fpt-scaled", {}, 20000),
    ("fpt-newton", {"kappa": 0.5}, 200),
])
def test_certificate_predicts_the_observed_rate_on_a_linear_map(method, kw, budget):
    prob = linear_problem()
    sol = engine.solve_horizon(prob, method, iterations=budget, tol=1e-9, certificate=True,
                               **kw)
    assert sol.converged
    rho, obs = sol.contraction, sol.contraction_observed
    assert 0.0 < rho < 1.0
    # the observed factor of the last 10 iterations: (1 − observed) within 2 % of (1 − ρ)
    assert abs((1.0 - obs) / (1.0 - rho) - 1.0) < 0.02, (rho, obs)
    # ... and the iterations it predicts from a midway iterate are the ones still taken
    half = sol.iterations // 2
    mid = engine.solve_horizon(prob, method, iterations=half, certificate=True,
                               certificate_tol=1e-9, **kw)
    assert abs(mid.iterations_to_tol / (sol.iterations - half) - 1.0) < 0.05, \
        (mid.iterations_to_tol, sol.iterations - half)
    if method == "fpt-newton":
        assert rho == 0.5 and mid.contraction == 0.5  # K = J there: |1 − κ|


def test_certificate_is_off_by_default_and_nan_for_newton():
    prob = linear_problem()
    assert math.isnan(engine.solve_horizon(prob, "fpt").contraction)
    assert math.isnan(engine.solve_horizon(prob, "newton").contraction)
    on = engine.solve_horizon(prob, "fpt", certificate=True)
    assert 0.0 < on.contraction < 1.0 and on.iterations_to_tol > 0


def test_fpt_scaled_never_raises_its_scaled_residual():
    for h in random_horizons(10, seed=5, N=(6, 30), dt=(1e-3, 5e-2)):
        prob = h.problem
        sol = engine.solve_horizon(prob, "fpt-scaled", iterations=100)
        S = np.abs(np.linalg.norm(prob.jacobian(prob.initial_guess(10.0)), axis=0)) ** -0.5
        res = []
        for k in range(0, sol.iterations + 1, 10):
            z = engine.solve_horizon(prob, "fpt-scaled", iterations=max(k, 1)).z if k else \
                prob.initial_guess(10.0)
            res.append(np.linalg.norm(S * prob.gradient(z)))
        assert np.all(np.diff(res) <= 1e-12 * res[0])
        assert sol.grad_norm[-1] < sol.grad_norm[0]


def _same(cfg):
    fast, ref = run_scenario(cfg), simulate(cfg)
    assert (fast.status, fast.reason) == (ref.status, ref.reason)
    for name in ref.arrays:
        np.testing.assert_array_equal(fast.arrays[name], ref.arrays[name], err_msg=name)
    for m in METRIC_NAMES[:-1]:
        a, b = fast.metrics[m], ref.metrics[m]
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=0), m
    return fast


@pytest.mark.parametrize("changes", [
    {"solver.method": "fpt-scaled"},
    {"solver.method": "fpt-newton", "solver.tol": 1e-9},
    {"solver.method": "fpt-newton", "solver.step_norm": "all", "solver.warm_start": True},
    {"solver.method": "fpt", "solver.certificate": True},
    {"solver.method": "fpt-scaled", "solver.certificate": True, "N": 8},
])
def test_scenario_kernel_equals_reference_loop_for_the_variants(changes):
    res = _same(config_replace(paper_scenario("fast-strict-soft"), {"T": 1.0, **changes}))
    rho = res.arrays["contraction_predicted"]
    solved = horizons_solved(res.arrays["solver_status"])
    if changes.get("solver.certificate"):
        assert np.all(np.isfinite(rho[solved])) and np.all(rho[solved] > 0)
    else:
        assert np.all(np.isnan(rho))
    assert np.all(np.isfinite(res.arrays["contraction_observed"][solved]))


def test_paper_presets_record_no_certificate():
    res = run_scenario(config_replace(paper_scenario("fast-loose-sharp"), {"T": 0.5}))
    assert res.status == "ok" and np.all(np.isnan(res.arrays["contraction_predicted"]))
    assert np.all(np.isnan(res.arrays["iterations_to_tol"]))
