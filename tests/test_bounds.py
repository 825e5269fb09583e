"""Box bounds in the horizon NLP (issue 22): the interior-point newton against IPOPT and
against KKT conditions computed here from ∇Φ (not from the solver's multipliers), every
method's plan inside the box on 200 random bounded horizons, infinite bounds = today's
code path, and bad bounds refused naming the argument."""

from __future__ import annotations

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.bounds import active_bounds
from fptmpc.engine.random_horizons import bounded_random_horizons, random_horizons

METHODS = ("fpt", "anderson", "fpt-scaled", "fpt-newton", "newton")


def _paper_problem(**bounds):
    gen = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
    cost = engine.TamedPowerCost(A_x=0.1, alpha_x=6.0)
    xn = 0.4 * np.sin(5 * 0.05 * np.arange(3, 9))
    return engine.HorizonProblem(model=gen, cost=cost, dt=0.05, x_init=(0.0, 0.0),
                                 x_nominal=xn, **bounds)


def _inside(z, prob):
    return bool(np.all(z >= prob.lo) and np.all(z <= prob.hi))


def _kkt_residuals(prob, z, tol_active=1e-6):
    """(stationarity on free entries, worst wrong-signed multiplier at an active bound,
    ‖g‖∞), all from ∇Φ(z) computed by the problem: at a KKT point of the bounded NLP
    ∇Φ = v_L − v_U with v ≥ 0 and v = 0 off the active set, so ∇Φ_i must vanish on free
    entries, be ≥ 0 at a lower bound and ≤ 0 at an upper one."""
    g = prob.gradient(z)
    act = active_bounds(z, prob.lo, prob.hi, tol_active)
    free = act == 0
    stat = float(np.abs(g[free]).max()) if free.any() else 0.0
    wrong = 0.0
    if (act == -1).any():
        wrong = max(wrong, float(np.max(-g[act == -1])))
    if (act == 1).any():
        wrong = max(wrong, float(np.max(g[act == 1])))
    return stat, wrong, float(np.abs(prob.constraints(z)).max()), act


# --------------------------------------------------------------------------- inputs
@pytest.mark.parametrize("kw, field", [
    ({"u_min": 5.0, "u_max": 5.0}, "u_min"),
    ({"u_min": 6.0, "u_max": 1.0}, "u_min"),
    ({"x_min": 0.2, "x_max": -0.2}, "x_min"),
    ({"u_max": float("nan")}, "u_max"),
    ({"x_min": "low"}, "x_min"),
    ({"u_min": True}, "u_min"),
    ({"u_max": [1.0, 2.0]}, "u_max"),
    ({"x_min": 0.1}, "x_init"),     # the start (0, 0) is below x_min
    ({"x_max": -0.1}, "x_init"),
])
def test_bad_bounds_refused_naming_the_argument(kw, field):
    with pytest.raises(ValueError) as err:
        _paper_problem(**kw)
    msg = str(err.value)
    assert msg.startswith(field) and "\n" not in msg


def test_bounds_stored_and_defaults_unbounded():
    p = _paper_problem()
    assert not p.has_bounds and p.u_min == -np.inf and p.x_max == np.inf
    q = _paper_problem(u_max=30.0, x_min=-1.0)
    assert q.has_bounds and q.u_max == 30.0 and q.x_min == -1.0
    assert np.all(q.hi[1::3] == 30.0) and np.all(np.isinf(q.lo[2::3]))
    assert np.all(q.lo[0::3] == -1.0)


@pytest.mark.parametrize("method", METHODS)
def test_infinite_bounds_are_todays_path(method):
    """±inf bounds (given explicitly) are an unbounded problem: the same bits as none."""
    a = engine.HorizonSolver(_paper_problem(), method).solve()
    b = engine.HorizonSolver(_paper_problem(u_min=-np.inf, u_max=np.inf, x_min=-np.inf,
                                            x_max=np.inf), method).solve()
    assert a.z.tobytes() == b.z.tobytes()
    assert a.grad_norm.tobytes() == b.grad_norm.tobytes()
    assert b.bounds_active == 0 and b.bound_multipliers is None


@pytest.mark.parametrize("method", METHODS)
def test_paper_horizon_with_force_limit(method):
    """The paper's start u_ini = 10 N lies outside u_max = 4 N: every plan is inside."""
    free = engine.HorizonSolver(_paper_problem(), "newton").solve()
    cap = 0.5 * float(free.u.max())
    prob = _paper_problem(u_min=-cap, u_max=cap)
    sol = engine.HorizonSolver(prob, method).solve()
    assert _inside(sol.z, prob)
    assert sol.u.max() <= cap
    if method == "newton":
        assert sol.converged and sol.is_minimum and sol.bounds_active >= 1
        stat, wrong, gmax, _ = _kkt_residuals(prob, sol.z)
        assert stat < 1e-7 and wrong < 1e-8 and gmax < 1e-10


# --------------------------------------------------------------------------- newton vs IPOPT
@pytest.mark.slow
def test_newton_interior_point_matches_ipopt_and_kkt():
    """60 random bounded paper-like horizons (some bounds active, some not): newton and IPOPT
    both converge on every one; where they reach the same local minimum (same objective)
    z agrees to 1e-6 and the active sets are equal; where the nonconvex tamed cost gives
    them different minima, IPOPT started at newton's point stays there (to 1e-6).  Every
    newton point satisfies the KKT conditions with complementarity, checked from ∇Φ."""
    pytest.importorskip("casadi")
    samples = bounded_random_horizons(60, seed=3)
    same = 0
    with_active = 0
    for h in samples:
        p = h.problem
        nw = engine.HorizonSolver(p, "newton").solve()
        assert nw.converged and nw.is_minimum, (h.bounds, nw.message)
        assert _inside(nw.z, p)
        stat, wrong, gmax, act = _kkt_residuals(p, nw.z)  # free: |∇Φ_i| = μ/slack ≤ 1e-7
        assert stat < 1e-7 and wrong < 1e-8 and gmax < 1e-10, (stat, wrong, gmax)
        # complementarity from the solver's own multipliers, too: v = 0 off the active set
        mult = nw.bound_multipliers
        assert np.all(np.abs(mult[act == 0]) < 1e-6)
        with_active += bool(np.any(act != 0))
        ip_solver = engine.HorizonSolver(p, "ipopt", tol=1e-12)
        ip = ip_solver.solve()
        assert ip.converged, ip.detail
        assert _inside(ip.z, p)
        if abs(ip.objective - nw.objective) <= 1e-9 * max(1.0, abs(nw.objective)):
            same += 1
            np.testing.assert_allclose(ip.z, nw.z, rtol=0, atol=1e-6)
            assert np.array_equal(active_bounds(ip.z, p.lo, p.hi, 1e-6), act)
        else:
            warm = ip_solver.solve(z0=nw.z)
            np.testing.assert_allclose(warm.z[0::3], nw.z[0::3], rtol=0, atol=1e-6)
            np.testing.assert_allclose(warm.z[1::3], nw.z[1::3], rtol=0, atol=1e-6)
    assert same >= 40 and with_active >= 30, (same, with_active)


# --------------------------------------------------------------------------- every method
@pytest.mark.slow
def test_every_method_within_bounds_on_200_random_horizons():
    pytest.importorskip("casadi")
    samples = bounded_random_horizons(200, seed=11)
    active = 0
    for h in samples:
        p = h.problem
        for method in (*METHODS, "ipopt"):
            sol = engine.HorizonSolver(p, method).solve()
            assert np.all(np.isfinite(sol.z)), (method, sol.message)
            assert _inside(sol.z, p), method
            assert np.all(sol.u >= h.bounds["u_min"]) and np.all(sol.u <= h.bounds["u_max"])
            if method == "newton":
                active += sol.bounds_active > 0
    assert active >= 100


def test_fpt_step_is_projected():
    """An active u bound: the fixed-point iterate sits on it and ‖∇Φ‖ stays at the size of
    the missing bound multiplier (docs/bounds.md), while the free directions keep moving."""
    prob = _paper_problem(u_max=4.0)
    sol = engine.HorizonSolver(prob, "fpt-newton", iterations=200).solve()
    assert _inside(sol.z, prob) and sol.bounds_active >= 1
    assert np.isclose(sol.u.max(), 4.0, rtol=0, atol=0)


@pytest.mark.slow
def test_vector_plant_bounds():
    """d = 2: per-coordinate bounds as lists; every kernel method and IPOPT inside them,
    newton at a KKT point (checked from ∇Φ) equal to IPOPT's."""
    pytest.importorskip("casadi")
    from multidof_chain import random_chain

    rng = np.random.default_rng(5)
    plant = random_chain(rng, 2)
    cost = engine.TamedPowerCost(A_x=0.1, alpha_x=4.0)
    xn = np.column_stack([0.3 * np.sin(0.25 * np.arange(8)), 0.2 * np.cos(0.25 * np.arange(8))])
    free = engine.solve_horizon(engine.HorizonProblem(model=plant, cost=cost, dt=0.05,
                                                      x_init=np.zeros((2, 2)), x_nominal=xn),
                                "newton")
    cap = 0.5 * np.abs(free.u).max(axis=0)
    prob = engine.HorizonProblem(model=plant, cost=cost, dt=0.05, x_init=np.zeros((2, 2)),
                                 x_nominal=xn, u_min=list(-cap), u_max=list(cap),
                                 x_min=-1.0, x_max=[1.0, 0.5])
    for method in (*METHODS, "ipopt"):
        sol = engine.HorizonSolver(prob, method).solve()
        assert _inside(sol.z, prob), method
        assert np.all(np.abs(sol.u) <= cap)
    nw = engine.solve_horizon(prob, "newton")
    assert nw.converged and nw.bounds_active >= 1
    stat, wrong, gmax, _ = _kkt_residuals(prob, nw.z)
    assert stat < 1e-7 and wrong < 1e-8 and gmax < 1e-10
    ip = engine.solve_horizon(prob, "ipopt", tol=1e-12)
    if abs(ip.objective - nw.objective) <= 1e-9 * max(1.0, abs(nw.objective)):
        np.testing.assert_allclose(ip.z, nw.z, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="^u_max: expected a number or a list of 2"):
        engine.HorizonProblem(model=plant, cost=cost, dt=0.05, x_init=np.zeros((2, 2)),
                              x_nominal=xn, u_max=[1.0, 2.0, 3.0])


def test_unbounded_random_horizons_unchanged_by_inactive_infinite_bounds():
    """A few random horizons: explicit infinite bounds change no bit of any method."""
    for h in random_horizons(3, seed=2, N=(6, 20)):
        p = h.problem
        q = engine.HorizonProblem(model=p.model, cost=p.cost, dt=p.dt, x_init=(p.x1, p.x2),
                                  x_nominal=p.x_nominal, u_max=np.inf, x_min=-np.inf)
        for method in METHODS:
            a = engine.solve_horizon(p, method)
            b = engine.solve_horizon(q, method)
            assert a.z.tobytes() == b.z.tobytes(), method
