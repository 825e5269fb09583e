"""The IPOPT loop (issue 23 item 4): the same plans as before, no Python callback per
iterate unless the ‖∇Φ‖ history is asked for, IPOPT's multipliers warm-started across
horizons as an option."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.bounds import active_bounds
from fptmpc.engine.config import config_replace, config_to_flat
from fptmpc.engine.status import SolverStatus
from fptmpc.store.inputs import scenario_id

pytest.importorskip("casadi")

PINNED = json.loads((Path(__file__).parent / "data" / "ipopt_plans.json").read_text())


def _cfg(**changes):
    return config_replace(engine.paper_scenario("fast-loose-sharp"),
                          {"T": 0.5, "solver.method": "ipopt", **changes})


def _pinned(name: str) -> np.ndarray:
    return np.array([[float(v) for v in row] for row in PINNED[name]])


@pytest.mark.slow
@pytest.mark.parametrize("history", [True, False])
def test_the_ipopt_loop_gives_the_plans_it_gave_before(history):
    res = engine.run_scenario(_cfg(**{"solver.ipopt_history": history}))
    assert res.status == "ok", res.reason
    np.testing.assert_allclose(res.arrays["x_plan"], _pinned("x_plan"), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(res.arrays["u_plan"], _pinned("u_plan"), rtol=1e-12, atol=1e-12)
    assert res.arrays["solver_iterations"].astype(int).tolist() == PINNED["solver_iterations"]


def _prob(**bounds):
    gen = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
    return engine.HorizonProblem(model=gen, cost=engine.TamedPowerCost(A_x=0.1, alpha_x=6.0),
                                 dt=0.05, x_init=(0.01, 0.02),
                                 x_nominal=0.4 * np.sin(0.25 * np.arange(3, 7)), **bounds)


def test_without_history_ipopt_runs_no_callback_and_keeps_start_and_answer():
    prob = _prob()
    on = engine.HorizonSolver(prob, "ipopt")
    off = engine.HorizonSolver(prob, "ipopt", history=False)
    assert on._ipopt._history is not None and off._ipopt._history is None
    a, b = on.solve(), off.solve()
    assert (a.z == b.z).all() and a.status == b.status and a.iterations == b.iterations
    assert b.grad_norm.shape == (b.iterations + 1,)
    assert np.isfinite(b.grad_norm[[0, -1]]).all() and np.isnan(b.grad_norm[1:-1]).all()
    assert b.grad_norm[-1] == a.grad_norm[-1]
    assert b.grad_norm[0] == pytest.approx(np.linalg.norm(prob.gradient(prob.initial_guess(
        10.0))))


def test_warm_multipliers_start_ipopt_from_the_given_lambda():
    prob = _prob()
    cold = engine.HorizonSolver(prob, "ipopt").solve()
    warm = engine.HorizonSolver(prob, "ipopt", warm_multipliers=True)
    again = warm.solve(z0=cold.z)  # from the solution itself, multipliers included
    assert again.converged and again.iterations <= 1
    np.testing.assert_allclose(again.z, cold.z, atol=1e-9)
    fresh = warm.solve()  # no start given: cold, the same as without the option
    assert (fresh.z == cold.z).all()


@pytest.mark.slow
def test_a_warm_started_ipopt_scenario_plans_as_the_cold_one():
    base = engine.run_scenario(_cfg(**{"solver.warm_start": True}))
    warm = engine.run_scenario(_cfg(**{"solver.warm_start": True,
                                       "solver.ipopt_warm_multipliers": True,
                                       "solver.ipopt_history": False}))
    assert base.status == warm.status == "ok", (base.reason, warm.reason)
    np.testing.assert_allclose(warm.arrays["x_plan"], base.arrays["x_plan"], atol=1e-7)
    assert warm.arrays["solver_iterations"].sum() <= base.arrays["solver_iterations"].sum()


def test_the_new_fields_keep_every_scenario_id_at_their_defaults():
    for name in engine.PAPER_SCENARIOS:
        flat = config_to_flat(engine.paper_scenario(name))
        assert scenario_id(json.dumps(flat, sort_keys=True)) == PINNED["ids"][name]
    assert scenario_id(json.dumps(config_to_flat(_cfg()), sort_keys=True)) == \
        PINNED["ids"]["ipopt-T0.5"]
    flat = config_to_flat(_cfg(**{"solver.ipopt_warm_multipliers": True}))
    assert flat["solver.ipopt_warm_multipliers"] is True


def test_ipopt_options_belong_to_ipopt_only():
    with pytest.raises(ValueError, match="history: not an option of method 'fpt'"):
        engine.HorizonSolver(_prob(), "fpt", history=False)


def _kkt(prob, z, tol_active=1e-6):
    """(stationarity on the free entries, worst wrong-signed ∇Φ_i at an active bound, ‖g‖∞)
    from ∇Φ(z) computed by the problem: at a KKT point of the bounded NLP ∇Φ = v_L − v_U,
    v ≥ 0, v = 0 off the active set."""
    g = prob.gradient(z)
    act = active_bounds(z, prob.lo, prob.hi, tol_active)
    stat = float(np.abs(g[act == 0]).max())
    wrong = max(float(np.max(-g[act == -1], initial=0.0)),
                float(np.max(g[act == 1], initial=0.0)))
    return stat, wrong, float(np.abs(prob.constraints(z)).max()), act


def test_warm_multipliers_with_a_box_start_from_the_bounded_answer():
    """solver.ipopt_warm_multipliers with bounds.u_min/u_max (docs/bounds.md): IPOPT started
    from a bounded answer's (x, u, λ) stays at it, inside the box, at a KKT point."""
    prob = _prob(u_min=0.8, u_max=10.0)  # the unbounded plan has u_1 = 27.2
    cold = engine.HorizonSolver(prob, "ipopt", tol=1e-10).solve()
    assert cold.converged, cold.detail
    warm = engine.HorizonSolver(prob, "ipopt", tol=1e-10, warm_multipliers=True)
    again = warm.solve(z0=cold.z)
    assert again.converged, again.detail
    for sol in (cold, again):
        assert np.all(sol.z >= prob.lo) and np.all(sol.z <= prob.hi)
        stat, wrong, gmax, act = _kkt(prob, sol.z)
        assert stat < 1e-8 and wrong < 1e-8 and gmax < 1e-12, (stat, wrong, gmax)
        assert act[1] == 1 and np.all(act[4::3] == 0)  # u_1 = u_max, the rest free
    np.testing.assert_allclose(again.z[0::3], cold.z[0::3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.z[1::3], cold.z[1::3], rtol=0, atol=1e-7)


@pytest.mark.slow
def test_a_bounded_scenario_with_warm_multipliers_plans_as_the_cold_one():
    box = {"solver.warm_start": True, "bounds.u_min": 1.0, "bounds.u_max": 3.0,
           "solver.ipopt_history": False}
    cold = engine.run_scenario(_cfg(**box))
    warm = engine.run_scenario(_cfg(**box, **{"solver.ipopt_warm_multipliers": True}))
    assert cold.status == warm.status == "ok", (cold.reason, warm.reason)
    for res in (cold, warm):
        u = res.arrays["u_plan"]
        assert np.all(u >= 1.0) and np.all(u <= 3.0)
        assert np.sum(np.isclose(u, 1.0) | np.isclose(u, 3.0)) >= 10  # the box binds
        assert np.all(res.arrays["solver_status"] == SolverStatus.CONVERGED)
        assert np.nanmax(res.arrays["constraint_residual"]) < 1e-12
    np.testing.assert_allclose(warm.arrays["x_plan"], cold.arrays["x_plan"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(warm.arrays["u_plan"], cold.arrays["u_plan"], rtol=0, atol=1e-8)
