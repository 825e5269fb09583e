"""Newton that finishes (issue 10, item 4): random paper-like horizons, verified minima."""

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.random_horizons import random_horizons

#: the sample: perturbed Table 1 generator and cost, Δt_h in [1 ms, 10 ms], N in [6, 100],
#: random measured start, the paper's solver start (x = nominal, u = 10 N, λ = 0)
SAMPLE = random_horizons(240, seed=2024, N=(6, 100), dt=(1e-3, 1e-2))


def dense_is_minimum(prob, z):
    """Inertia of the dense J by eigenvalues: exactly n negative, none near zero."""
    ev = np.linalg.eigvalsh(prob.jacobian(z))
    small = np.abs(ev) <= 1e-12 * np.abs(ev).max()
    return int(np.sum(ev < 0)) == prob.n and not small.any()


@pytest.mark.slow
def test_newton_reaches_a_verified_minimum_on_99_percent_of_random_horizons():
    ok, failures = 0, []
    for h in SAMPLE:
        prob = h.problem
        sol = engine.solve_horizon(prob, "newton")  # default budget: max_iter = 100
        residual = np.linalg.norm(prob.gradient(sol.z))  # recomputed, not the report
        if residual < 1e-9 and sol.converged:
            # every success is a minimum, by the solver's inertia and by eigenvalues
            assert sol.is_minimum is True and sol.inertia == (2 * prob.n, prob.n, 0)
            assert dense_is_minimum(prob, sol.z)
            ok += 1
        else:
            failures.append((h.N, h.dt, sol.message, residual))
            # every failure says so: a status other than converged, no claim of a minimum
            assert not sol.converged and sol.message != "converged"
            assert sol.is_minimum is not True
    assert ok >= 0.99 * len(SAMPLE), failures


@pytest.mark.slow
def test_newton_iteration_counts_against_ipopt():
    """Same NLP, same start (IPOPT through CasADi, multipliers started at 0): Newton needs
    no more iterations than IPOPT in the median, and fewer in the worst case."""
    n_nw, n_ip = [], []
    for h in SAMPLE[:60]:
        prob = h.problem
        nw = engine.solve_horizon(prob, "newton", max_iter=500)
        ip = engine.solve_horizon(prob, "ipopt", max_iter=500)
        assert nw.converged and ip.grad_norm[-1] < 1e-7, (h.N, h.dt, ip.detail)
        n_nw.append(nw.iterations)
        n_ip.append(ip.iterations)
    assert np.median(n_nw) <= np.median(n_ip)
    assert max(n_nw) < max(n_ip)


def test_convexified_kkt_matrix_keeps_newton_local_convergence():
    """Near a minimum J has the right inertia, K = J, and the error squares per step."""
    prob = SAMPLE[0].problem
    ref = engine.solve_horizon(prob, "newton", tol=1e-13)
    start = ref.z.copy()
    start[0::3] += 1e-4
    sol = engine.solve_horizon(prob, "newton", z0=start, tol=1e-13)
    g = sol.grad_norm
    assert sol.converged and sol.regularization == 0.0
    ratios = g[2:] / g[1:-1] ** 2
    assert np.all(ratios[g[1:-1] > 1e-8] < 1e4)  # quadratic: ‖∇Φ‖_k+1 ≲ C ‖∇Φ‖_k²
    np.testing.assert_allclose(sol.z, ref.z, atol=1e-9)


@pytest.mark.parametrize("N", [6, 40])
def test_newton_from_the_paper_start_on_the_paper_horizon(N):
    xn = 0.4 * np.sin(5.0 * 0.05 * np.arange(3, N + 1))
    prob = engine.HorizonProblem(model=engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7),
                                 cost=engine.TamedPowerCost(A_x=0.1, alpha_x=6.0), dt=0.05,
                                 x_init=(0.0, 0.0), x_nominal=xn)
    sol = engine.solve_horizon(prob, "newton")
    assert sol.converged and sol.is_minimum and np.linalg.norm(prob.gradient(sol.z)) < 1e-10
