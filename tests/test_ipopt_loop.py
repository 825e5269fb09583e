"""The IPOPT loop (issue 23 item 4): the same plans as before, no Python callback per
iterate unless the ‖∇Φ‖ history is asked for, IPOPT's multipliers warm-started across
horizons as an option."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.config import config_replace, config_to_flat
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


def _prob():
    gen = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
    return engine.HorizonProblem(model=gen, cost=engine.TamedPowerCost(A_x=0.1, alpha_x=6.0),
                                 dt=0.05, x_init=(0.01, 0.02),
                                 x_nominal=0.4 * np.sin(0.25 * np.arange(3, 7)))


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
