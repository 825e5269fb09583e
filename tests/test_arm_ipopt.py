"""IPOPT for plants with d > 1 coordinates (issue 20): CasADi's f is built from the
plant's expressions (the two-link arm, vector expression plants), so method "ipopt" plans
the arm, and its minimum is newton's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.config import config_replace

ca = pytest.importorskip("casadi")

ROOT = Path(__file__).resolve().parents[1]


def _arm_horizon(rng: np.random.Generator) -> engine.HorizonProblem:
    N = int(rng.integers(5, 12))
    arm = engine.TwoLinkArm(m1=rng.uniform(0.8, 1.2), m2=rng.uniform(0.8, 1.2),
                            b1=rng.uniform(0.05, 0.2), lc2=rng.uniform(0.4, 0.6))
    cost = engine.TamedPowerCost(A_x=0.05, A_u=[50.0, 20.0], B_x=rng.uniform(1, 10))
    dt = 0.05
    q1 = rng.uniform(-0.5, 0.5, 2)
    q2 = q1 + dt * rng.normal(size=2) * 0.2
    xn = q1 + 0.3 * np.sin(np.outer(dt * np.arange(3, N + 1), [2.0, 3.0]))
    return engine.HorizonProblem(model=arm, cost=cost, dt=dt, x_init=(q1, q2), x_nominal=xn)


def test_casadi_f_of_the_arm_and_of_a_vector_expression_plant_equals_their_vf():
    from fptmpc.engine.ipopt import casadi_vf

    arm = engine.TwoLinkArm(m2=1.3)
    chain = engine.ExpressionPlant(f=["-k*q1 + c*(q2 - q1) + u1", "-k*q2*abs(q2) + u2*m"],
                                   coords=["q1", "q2"], inputs=["u1", "u2"],
                                   params={"k": 2.0, "c": 0.5, "m": 1.5})
    rng = np.random.default_rng(3)
    for plant in (arm, chain):
        f = casadi_vf(ca, plant)  # checks itself against vf at 4 points
        q, v, u = rng.uniform(-1, 1, (3, 2))
        want = np.empty(2)
        type(plant).vf(q, v, u, plant.theta, want)
        got = np.asarray(f(q, v, u, plant.theta)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


@pytest.mark.slow
def test_ipopt_on_random_arm_horizons_converges_to_newtons_minimum():
    rng = np.random.default_rng(5)
    verified = 0
    for _ in range(25):
        prob = _arm_horizon(rng)
        ri = engine.HorizonSolver(prob, "ipopt", history=False).solve()
        if not (ri.converged and ri.is_minimum):
            continue
        n = prob.n * prob.d
        assert ri.inertia == (2 * n, n, 0)
        assert np.linalg.norm(prob.gradient(ri.z)) < 1e-8
        verified += 1
        rn = engine.HorizonSolver(prob, "newton").solve()
        if not rn.converged:  # newton's globalisation from the start: started at IPOPT's
            rn = engine.HorizonSolver(prob, "newton").solve(z0=ri.z)
        assert rn.is_minimum
        assert np.max(np.abs(rn.z - ri.z)) <= 1e-7 * max(1.0, np.abs(ri.z).max())
    assert verified >= 20


@pytest.mark.slow
def test_an_arm_scenario_runs_with_ipopt():
    from fptmpc.studies.spec import load_study

    cfg = load_study(ROOT / "studies" / "arm2.toml").expand()[0].config
    cfg = config_replace(cfg, {"T": 0.15, "solver.method": "ipopt",
                               "solver.ipopt_history": False})
    res = engine.run_scenario(cfg)
    assert res.status == "ok", res.reason
    assert np.isfinite(res.arrays["u_plan"]).all()
