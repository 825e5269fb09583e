"""Horizon solvers checked by residuals, an independent NLP solve and a NumPy reference."""

import numpy as np
import pytest
from scipy.optimize import minimize

from fptmpc import engine
from fptmpc.engine.reference import DuffingReference
from fptmpc.engine.solvers import band_ldlt

GEN = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)  # Traj. Generator (Table 1)
DT_H = 0.05


def paper_problem(N, alpha_x, A_x, x1=0.0, x2=0.0, model=GEN):
    xn = 0.4 * np.sin(5.0 * DT_H * np.arange(3, N + 1))
    cost = engine.TamedPowerCost(A_x=A_x, alpha_x=alpha_x)
    return engine.HorizonProblem(model=model, cost=cost, dt=DT_H, x_init=(x1, x2), x_nominal=xn)


def dense_inertia(J):
    ev = np.linalg.eigvalsh(J)
    tol = 1e-12 * np.abs(ev).max()
    return int(np.sum(ev > tol)), int(np.sum(ev < -tol)), int(np.sum(np.abs(ev) <= tol))


@pytest.mark.slow
@pytest.mark.parametrize("N", [6, 10, 40, 100])
@pytest.mark.parametrize("alpha_x", [2.0, 6.0])
@pytest.mark.parametrize("A_x", [0.1, 0.05])
def test_newton_reaches_a_minimum_from_the_paper_start(N, alpha_x, A_x):
    prob = paper_problem(N, alpha_x, A_x)
    sol = engine.solve_horizon(prob, method="newton")  # x = nominal, u = 10, λ = 0
    residual = np.linalg.norm(prob.gradient(sol.z))  # recomputed, not the solver's report
    assert residual < 1e-9
    assert sol.converged and sol.is_minimum
    n = N - 2
    assert sol.inertia == (2 * n, n, 0)
    if N <= 40:
        assert dense_inertia(prob.jacobian(sol.z)) == (2 * n, n, 0)
    np.testing.assert_allclose(sol.grad_norm[0], np.linalg.norm(prob.gradient(
        prob.initial_guess(10.0))))


def _slsqp(prob):
    n = prob.n
    lam0 = np.zeros(n)

    def obj(y):
        return prob.cost_value(prob.pack(y[:n], y[n:], lam0))

    def cons(y):
        return prob.constraints(prob.pack(y[:n], y[n:], lam0))

    y0 = np.concatenate((prob.x_nominal, np.full(n, 10.0)))
    r = minimize(obj, y0, method="SLSQP", constraints=[{"type": "eq", "fun": cons}],
                 options={"ftol": 1e-14, "maxiter": 500})
    assert np.abs(cons(r.x)).max() < 1e-9
    return r


@pytest.mark.parametrize("alpha_x", [2.0, 6.0])
@pytest.mark.parametrize("A_x", [0.1, 0.05])
@pytest.mark.parametrize("x_init", [(0.0, 0.0), (0.2, 0.25)])
def test_newton_matches_an_independent_nlp_solve_on_small_horizons(alpha_x, A_x, x_init):
    prob = paper_problem(6, alpha_x, A_x, *x_init)
    sol = engine.solve_horizon(prob, method="newton")
    r = _slsqp(prob)
    assert prob.cost_value(sol.z) == pytest.approx(r.fun, rel=1e-7)
    np.testing.assert_allclose(sol.x, r.x[:4], atol=1e-6)
    np.testing.assert_allclose(sol.u, r.x[4:], atol=1e-4)


@pytest.mark.slow
def test_on_nonconvex_large_horizons_both_solutions_are_verified_minima():
    prob = paper_problem(12, 6.0, 0.05)
    sol = engine.solve_horizon(prob, method="newton")
    r = _slsqp(prob)
    n = prob.n
    # multipliers of the SLSQP point by least squares on the x/u rows of ∇Φ = 0
    z = prob.pack(r.x[:n], r.x[n:], np.zeros(n))
    Jd = prob.jacobian(z)
    lam_idx = np.arange(2, 3 * n, 3)
    xu_idx = np.setdiff1d(np.arange(3 * n), lam_idx)
    lam, *_ = np.linalg.lstsq(Jd[np.ix_(xu_idx, lam_idx)], -prob.gradient(z)[xu_idx], rcond=None)
    z[lam_idx] = lam
    polished = engine.solve_horizon(prob, method="newton", z0=z)
    for s in (sol, polished):
        assert np.linalg.norm(prob.gradient(s.z)) < 1e-9
        assert dense_inertia(prob.jacobian(s.z)) == (2 * n, n, 0)
    np.testing.assert_allclose(polished.x, r.x[:n], atol=1e-5)  # polishing did not move it


def test_newton_reports_a_kkt_point_that_is_not_a_minimum():
    # start exactly at a KKT point with the wrong inertia: maximise instead of minimise
    prob = paper_problem(6, 2.0, 0.1)
    sol = engine.solve_horizon(prob, method="newton")
    neg = engine.HorizonProblem(model=GEN, cost=engine.TamedPowerCost(A_x=0.1, alpha_x=2.0,
                                B_x=0.0, B_u=0.0), dt=DT_H, x_init=(0.0, 0.0),
                                x_nominal=prob.x_nominal)
    # with zero cost weights every feasible point with λ = 0 is a KKT point whose
    # reduced Hessian is 0: not a strict minimum
    z = sol.z.copy()
    z[2::3] = 0.0
    res = engine.solve_horizon(neg, method="newton", z0=z)
    assert res.is_minimum is False
    assert res.message in ("not_minimum", "max_iter", "linesearch_failed")


def test_fpt_history_is_the_gradient_norm_at_each_iterate():
    prob = paper_problem(6, 6.0, 0.1)
    full = engine.solve_horizon(prob, method="fpt", iterations=100)
    assert full.grad_norm.shape == (101,)
    for k in (1, 7, 50):
        part = engine.solve_horizon(prob, method="fpt", iterations=k)
        assert np.linalg.norm(prob.gradient(part.z)) == pytest.approx(full.grad_norm[k], rel=1e-12)
    assert np.linalg.norm(prob.gradient(full.z)) == pytest.approx(full.grad_norm[-1], rel=1e-12)


@pytest.mark.parametrize("N", [6, 30])
def test_fpt_equals_the_numpy_reference_iteration(N):
    x1, x2 = 0.05, 0.08
    prob = paper_problem(N, 2.0, 0.05, x1, x2)
    A_opt = -0.05
    sol = engine.solve_horizon(prob, method="fpt", iterations=100, A_opt=A_opt)
    ref = DuffingReference(0.9, 90.0, 0.4, 0.7, 0.05, 2.0, 1.0, 3.0, 1.0, 1.0, 0.01, 1e-6,
                           DT_H, x1, x2, prob.x_nominal)
    n = N - 2
    X0 = np.concatenate((prob.x_nominal, np.full(n, 10.0), np.zeros(n)))
    X, hist = ref.fpt(X0, 100, A_opt)
    np.testing.assert_allclose(sol.z, ref.to_interleaved(X), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.grad_norm, hist, rtol=1e-9)


@pytest.mark.parametrize("alpha_x", [2.0, 6.0])
def test_fpt_safe_step_decreases_the_gradient_norm(alpha_x):
    prob = paper_problem(6, alpha_x, 0.05)
    sol = engine.solve_horizon(prob, method="fpt", iterations=100)
    assert sol.A_opt < 0
    # a descent method on ½‖∇Φ‖² once λ_max(JᵀJ) is known; the very first step may
    # overshoot because at the paper's start e = 0, where the softened h_q'' is 0
    assert np.all(np.diff(sol.grad_norm[1:]) <= 1e-12)
    assert sol.grad_norm[-1] < sol.grad_norm[0]


def test_fpt_with_tolerance_stops_early_and_reports_converged():
    prob = paper_problem(6, 2.0, 0.1)
    fixed = engine.solve_horizon(prob, method="fpt", iterations=100)
    tol = fixed.grad_norm[40]
    sol = engine.solve_horizon(prob, method="fpt", iterations=100, tol=tol * 1.0000001)
    assert sol.converged and sol.iterations == 40
    assert np.linalg.norm(prob.gradient(sol.z)) < tol * 1.0000001
    assert sol.grad_norm.shape == (41,) and np.all(np.isfinite(sol.grad_norm))
    np.testing.assert_array_equal(sol.grad_norm, fixed.grad_norm[:41])


@pytest.mark.parametrize("N", [6, 40])
def test_anderson_beats_plain_fpt_on_the_same_budget(N):
    for alpha_x, A_x in ((2.0, 0.1), (6.0, 0.05)):
        prob = paper_problem(N, alpha_x, A_x)
        plain = engine.solve_horizon(prob, method="fpt", iterations=100)
        acc = engine.solve_horizon(prob, method="anderson", iterations=100, memory=5)
        r_acc = np.linalg.norm(prob.gradient(acc.z))
        assert r_acc == pytest.approx(acc.grad_norm[~np.isnan(acc.grad_norm)][-1], rel=1e-12)
        assert r_acc < np.linalg.norm(prob.gradient(plain.z))


def test_anderson_converges_near_a_minimum_where_plain_fpt_crawls():
    prob = paper_problem(6, 2.0, 0.1)
    ref = engine.solve_horizon(prob, method="newton")
    start = ref.z.copy()
    start[0::3] += 1e-3
    start[1::3] += 0.05
    acc = engine.solve_horizon(prob, method="anderson", z0=start, iterations=3000, tol=1e-9,
                               memory=8)
    plain = engine.solve_horizon(prob, method="fpt", z0=start, iterations=3000, tol=1e-9)
    assert acc.converged and np.linalg.norm(prob.gradient(acc.z)) < 1e-9
    np.testing.assert_allclose(acc.x, ref.x, atol=1e-8)
    assert not plain.converged  # slow JᵀJ modes (u–λ coupling Δt²/m) need ~1e5 plain steps


def test_banded_ldlt_inertia_matches_eigenvalues():
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = 30
        A = np.zeros((n, n))
        for d in range(9):
            vals = rng.normal(size=n - d)
            A[np.arange(d, n), np.arange(n - d)] = vals
        A = A + A.T
        band = np.array([np.concatenate((np.diag(A, -d), np.zeros(d))) for d in range(9)])
        W = np.zeros_like(band)
        npos, nneg, nsmall = band_ldlt(band, 0.0, 0.0, W, 1e-14)
        assert nsmall == 0
        assert (npos, nneg, 0) == dense_inertia(A)


def test_jtj_eigenvalues_equal_dense_eigvalsh_of_jtj():
    for N in (6, 20):
        prob = paper_problem(N, 6.0, 0.1)
        z = engine.solve_horizon(prob, method="fpt").z
        J = prob.jacobian(z)
        ev = engine.jtj_eigenvalues(prob, z)
        np.testing.assert_allclose(ev, np.linalg.eigvalsh(J.T @ J), rtol=1e-8,
                                   atol=1e-12 * ev.max())
        assert np.all(ev >= 0) and np.all(np.diff(ev) >= 0)


@pytest.mark.slow
def test_banded_and_extreme_eigenvalue_paths_agree_with_dense():
    prob = paper_problem(120, 2.0, 0.05)  # 354 unknowns: the banded LAPACK path
    z = engine.solve_horizon(prob, method="fpt").z
    J = prob.jacobian(z)
    dense = np.sort(np.linalg.eigvalsh(J) ** 2)
    ev = engine.jtj_eigenvalues(prob, z)
    np.testing.assert_allclose(ev, dense, rtol=1e-7, atol=1e-10 * dense.max())
    lo, hi = engine.extreme_jtj_eigenvalues(prob, z)
    assert lo == pytest.approx(dense[0], rel=1e-6)
    assert hi == pytest.approx(dense[-1], rel=1e-8)
    with pytest.raises(ValueError, match="rtol"):
        engine.extreme_jtj_eigenvalues(prob, z, rtol=0.0)
    _, dphi = engine.phi_fixed_point("tanh", 2.0)
    rho = engine.contraction_factor(prob, z, A_opt=-0.05)
    assert rho == pytest.approx(max(abs(1 - 0.05 * dphi * dense[0]),
                                    abs(1 - 0.05 * dphi * dense[-1])), rel=1e-9)


@pytest.mark.parametrize("N", [5, 6, 13, 40])
def test_extreme_eigenvalue_bisection_at_random_points(N):
    """Inertia-count bisection brackets min/max |eig J| at indefinite, far-from-optimal z."""
    prob = paper_problem(N, 6.0, 0.1)
    rng = np.random.default_rng(N)
    for scale in (0.1, 3.0, 30.0):
        z = prob.initial_guess(10.0) + scale * rng.standard_normal(prob.size)
        dense = np.sort(np.linalg.eigvalsh(prob.jacobian(z)) ** 2)
        lo, hi = engine.extreme_jtj_eigenvalues(prob, z, rtol=1e-12)
        assert lo == pytest.approx(dense[0], rel=1e-7)
        assert hi == pytest.approx(dense[-1], rel=1e-10)


def test_phi_fixed_points():
    xi, d = engine.phi_fixed_point("tanh", 2.0)
    assert xi == pytest.approx(1.915008, abs=1e-6) and d == pytest.approx(0.166372, abs=1e-6)
    assert xi == pytest.approx(2 * np.tanh(xi), abs=1e-14)
    xi, d = engine.phi_fixed_point("algebraic", 3.0)
    assert xi == pytest.approx(3 * xi / (1 + xi)) and d == pytest.approx(1 / 3)


@pytest.mark.slow
def test_van_der_pol_horizon_solves():
    vdp = engine.VanDerPol(m=1.0, k=4.0, mu=1.0)
    prob = paper_problem(20, 2.0, 0.1, model=vdp)
    sol = engine.solve_horizon(prob, method="newton")
    assert np.linalg.norm(prob.gradient(sol.z)) < 1e-9 and sol.is_minimum
