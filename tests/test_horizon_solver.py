"""HorizonSolver: build once, solve many; honest results (issue 10, items 3 and 5)."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine import solvers
from fptmpc.engine.random_horizons import random_horizons

GEN = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
DT = 0.05
KERNEL_METHODS = ("fpt", "anderson", "fpt-scaled", "fpt-newton", "newton")


def problem(N=6, x_init=(0.0, 0.0), phase=0.0):
    xn = 0.4 * np.sin(5.0 * DT * np.arange(3, N + 1) + phase)
    return engine.HorizonProblem(model=GEN, cost=engine.TamedPowerCost(A_x=0.05, alpha_x=2.0),
                                 dt=DT, x_init=x_init, x_nominal=xn)


@pytest.mark.parametrize("method", KERNEL_METHODS)
def test_solver_reused_over_many_horizons_equals_fresh_solves(method):
    prob = problem()
    opts = {} if method == "newton" else {"tol": 1e-9}
    solver = engine.HorizonSolver(prob, method, **opts)
    buffers = (solver._hist, solver._ws, solver._wb, solver._z, solver._opts)
    first = None
    for k, (x1, v1) in enumerate([(0.0, 0.0), (0.05, 0.8), (-0.1, -1.2), (0.0, 0.0)]):
        xi = (x1, x1 + DT * v1)
        xn = 0.4 * np.sin(5.0 * DT * np.arange(3, 7) + 0.3 * k)
        sol = solver.solve(x_init=xi, x_nominal=xn)
        fresh = engine.solve_horizon(problem(x_init=xi, phase=0.3 * k), method, **opts)
        np.testing.assert_array_equal(sol.z, fresh.z)
        np.testing.assert_array_equal(sol.grad_norm, fresh.grad_norm)
        assert (sol.status, sol.iterations) == (fresh.status, fresh.iterations)
        # the residual recomputed from the returned plan, not the solver's report
        assert np.linalg.norm(prob.gradient(sol.z)) == pytest.approx(sol.grad_norm[-1],
                                                                      rel=1e-12, abs=1e-300)
        if first is None:
            first = (sol, sol.z.copy(), sol.grad_norm.copy())
    # the same buffers every call, and results that do not alias them
    assert buffers == (solver._hist, solver._ws, solver._wb, solver._z, solver._opts)
    np.testing.assert_array_equal(first[0].z, first[1])
    np.testing.assert_array_equal(first[0].grad_norm, first[2])
    assert first[0].z is not solver._z


def test_every_solve_argument_is_optional_and_defaults_to_the_problem():
    prob = problem()
    solver = engine.HorizonSolver(prob, "fpt", iterations=20)
    a = solver.solve()
    b = solver.solve(x_init=(prob.x1, prob.x2), x_nominal=prob.x_nominal.copy(),
                     z0=prob.initial_guess(10.0))
    np.testing.assert_array_equal(a.z, b.z)
    warm = solver.solve(z0=a.z)
    assert warm.grad_norm[0] == pytest.approx(a.grad_norm[-1], rel=1e-15)


def test_solve_validates_only_the_changing_inputs(monkeypatch):
    prob = problem()
    solver = engine.HorizonSolver(prob, "newton")

    def boom(*args, **kw):
        raise AssertionError("options re-validated per call")

    monkeypatch.setattr(solvers, "_checked_options", boom)
    monkeypatch.setattr(solvers, "solver_options", boom)
    assert solver.solve().converged
    with pytest.raises(ValueError, match=r"x_init: expected length 2"):
        solver.solve(x_init=(0.0,))
    with pytest.raises(ValueError, match=r"x_nominal: all values must be finite"):
        solver.solve(x_nominal=[0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"z: expected length 12"):
        solver.solve(z0=np.zeros(3))


@pytest.mark.parametrize("method", KERNEL_METHODS + ("ipopt",))
@pytest.mark.slow
def test_history_has_exactly_iterations_plus_one_finite_entries(method):
    for h in random_horizons(6, seed=3, N=(6, 30), dt=(1e-3, 5e-2)):
        prob = h.problem
        opts = {} if method in ("newton", "ipopt") else {"tol": 1e-8, "iterations": 60}
        sol = engine.solve_horizon(prob, method, **opts)
        assert sol.grad_norm.shape == (sol.iterations + 1,)
        assert np.all(np.isfinite(sol.grad_norm))
        if method != "ipopt":  # IPOPT starts from its own multiplier estimate (test_ipopt)
            assert sol.grad_norm[0] == pytest.approx(np.linalg.norm(prob.gradient(
                prob.initial_guess(10.0))), rel=1e-12)
        assert sol.grad_norm[-1] == pytest.approx(np.linalg.norm(prob.gradient(sol.z)),
                                                  rel=1e-9, abs=1e-300)
        # objective and time, like scipy's OptimizeResult
        assert sol.objective == pytest.approx(prob.cost_value(sol.z), rel=1e-14)
        assert sol.fun == sol.objective and sol.success == sol.converged
        assert 0.0 < sol.time_s < 60.0
        if sol.converged:
            assert sol.is_minimum is not None
            n = prob.n
            ev = np.linalg.eigvalsh(prob.jacobian(sol.z))
            dense_min = bool(np.sum(ev < 0) == n and np.all(np.abs(ev) > 1e-12 * abs(ev).max()))
            assert sol.is_minimum == dense_min
        else:
            assert sol.is_minimum in (None, False)


def test_is_minimum_is_none_unless_converged():
    prob = problem(N=10)
    fpt = engine.solve_horizon(prob, "fpt")  # the paper's 100 iterations: max_iter
    assert fpt.message == "max_iter" and fpt.is_minimum is None and fpt.inertia is None
    nw = engine.solve_horizon(prob, "newton", max_iter=2)
    assert nw.message == "max_iter" and nw.is_minimum is None
    assert nw.inertia is not None  # reported, but no claim of a minimum
    ok = engine.solve_horizon(prob, "newton")
    assert ok.converged and ok.is_minimum is True


@pytest.mark.parametrize("method, option, owner", [
    ("newton", "iterations", "fpt"),
    ("fpt", "max_iter", "newton"),
    ("fpt", "memory", "anderson"),
    ("newton", "A_opt", "fpt"),
    ("fpt-scaled", "step_norm", "fpt-newton"),
    ("ipopt", "certificate", "fpt"),
])
def test_options_of_another_method_are_refused(method, option, owner):
    with pytest.raises(ValueError, match=rf"{option}: not an option of method '{method}' "
                                         rf"\(it belongs to .*{owner}"):
        engine.solve_horizon(problem(), method, **{option: 3})
    with pytest.raises(ValueError, match=rf"{option}: not an option of method '{method}'"):
        engine.HorizonSolver(problem(), method, **{option: 3})


def test_unknown_option_is_refused_with_the_list():
    with pytest.raises(ValueError, match=r"maxiter: not an option of method 'newton' \(no "
                                         r"method takes it\); newton takes u_ini, tol, max_iter"):
        engine.solve_horizon(problem(), "newton", maxiter=3)


def test_newton_budget_is_max_iter():
    sol = engine.solve_horizon(problem(N=20), "newton", max_iter=3)
    assert sol.iterations == 3 and sol.grad_norm.shape == (4,) and not sol.converged


def test_the_problem_keeps_its_own_nominal_and_a_refused_call_changes_nothing():
    xn = 0.4 * np.sin(5 * 0.05 * np.arange(3, 7))
    mine = xn.copy()
    prob = engine.HorizonProblem(model=engine.Duffing(), cost=engine.TamedPowerCost(),
                                 dt=0.05, x_init=(0.0, 0.0), x_nominal=mine)
    solver = engine.HorizonSolver(prob, "newton")
    first = solver.solve()
    solver.solve(x_nominal=np.zeros(4))
    np.testing.assert_array_equal(mine, xn)  # the caller's array is not the problem's
    mine[:] = 5.0
    assert not np.any(prob.x_nominal == 5.0)
    solver.solve(x_nominal=xn)
    with pytest.raises(ValueError, match=r"^z: "):
        solver.solve(x_init=(0.3, 0.3), z0="bad")
    assert (prob.x1, prob.x2) == (0.0, 0.0)
    np.testing.assert_array_equal(solver.solve().z, first.z)


def test_method_and_budgets_are_checked_with_the_field_named():
    prob = problem()
    with pytest.raises(ValueError, match=r"^method: must be one of .*got \['fpt'\]"):
        engine.solve_horizon(prob, ["fpt"])
    with pytest.raises(ValueError, match=r"^iterations: must be in \[1, 1000000\]"):
        engine.HorizonSolver(prob, "fpt", iterations=10**10)
    with pytest.raises(ValueError, match=r"^max_iter: must be in \[1, 100000\]"):
        engine.HorizonSolver(prob, "newton", max_iter=10**12)


@pytest.mark.parametrize("method", ["newton", "fpt-newton"])
def test_newton_without_a_usable_kkt_factor_is_solver_failed_not_nonfinite(method):
    prob = engine.HorizonProblem(model=engine.Duffing(), cost=engine.PowerCost(), dt=0.05,
                                 x_init=(0.0, 0.0), x_nominal=np.zeros(8))
    sol = engine.solve_horizon(prob, method, u_ini=1e60)
    assert np.all(np.isfinite(sol.z)) and np.all(np.isfinite(prob.gradient(sol.z)))
    assert sol.message == "solver_failed" and not sol.converged
    assert "no usable KKT factor" in sol.detail


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_solver_kernel_is_ready_when_the_solver_is_built():
    """time_s of the first solve is the solve's: building the solver compiles or loads the
    kernel (a zero-iteration call), so in a fresh process its signature exists before any
    solve, and the first solve's time_s is far below the load."""
    script = textwrap.dedent("""
        import time
        import numpy as np
        from fptmpc import engine
        prob = engine.HorizonProblem(model=engine.Duffing(), cost=engine.TamedPowerCost(),
                                     dt=0.05, x_init=(0.0, 0.0), x_nominal=np.zeros(4) + 0.1)
        from fptmpc.engine.kernels import plan_kernels
        before = bool(plan_kernels(prob.model.derivs, ("fpt",), False).solve.signatures)
        t0 = time.perf_counter()
        solver = engine.HorizonSolver(prob, "fpt")
        load = time.perf_counter() - t0
        after = bool(solver._sk.solve.signatures)
        print(before, after, solver.solve().time_s < 0.5 * load)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=600, check=True).stdout.split()
    assert out == ["False", "True", "True"]
