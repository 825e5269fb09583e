"""IPOPT as a reference planner (issue 12, item 2): same NLP, same start, in the loop,
built once per process, and refused with the install command without CasADi."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from numba import njit

from fptmpc import engine
from fptmpc.engine import ipopt
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.config import config_replace
from fptmpc.engine.presets import paper_scenario
from fptmpc.engine.random_horizons import random_horizons
from fptmpc.engine.status import SolverStatus

HINT = "pip install 'fptmpc[ipopt]'"


def convex_horizon(N=8, dt=0.05):
    """A horizon whose minimum is unique: linear plant, quadratic costs (a convex QP)."""
    cost = engine.PowerCost(A_x=0.1, alpha_x=2.0, A_u=5.0, alpha_u=2.0, w=1e-12)
    xn = 0.4 * np.sin(5 * dt * np.arange(3, N + 1))
    return engine.HorizonProblem(model=engine.Duffing(m=0.9, k=90.0, l=0.0, b=0.7), cost=cost,
                                 dt=dt, x_init=(0.02, 0.05), x_nominal=xn)


def convex_scenario(method, T=0.3):
    """A short paper scenario whose generator is linear and whose costs are quadratic."""
    return config_replace(paper_scenario("fast-loose-soft"), {
        "T": T, "generator.params.l": 0.0, "cost.kind": "power", "cost.alpha_x": 2.0,
        "cost.alpha_u": 2.0, "cost.A_u": 5.0, "cost.w": 1e-12, "solver.method": method})


@pytest.mark.slow
def test_ipopt_finds_newtons_plan_where_the_minimum_is_unique():
    prob = convex_horizon()
    nw = engine.solve_horizon(prob, "newton", tol=1e-12)
    ip = engine.solve_horizon(prob, "ipopt", tol=1e-12)
    assert ip.converged and ip.is_minimum and ip.detail == "Solve_Succeeded"
    assert np.linalg.norm(prob.gradient(ip.z)) < 1e-8  # by the engine, not IPOPT's report
    np.testing.assert_allclose(ip.x, nw.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ip.u, nw.u, atol=1e-7, rtol=0)
    np.testing.assert_allclose(ip.lam, nw.lam, atol=1e-6, rtol=1e-9)  # same sign convention
    assert ip.objective == pytest.approx(nw.objective, rel=1e-12)
    assert ip.grad_norm.shape == (ip.iterations + 1,)
    # same start: IPOPT's first iterate is the engine's (x, u) (x = nominal, u = 10); its
    # multipliers start from IPOPT's own least-squares estimate
    built = ipopt.ipopt_for(type(prob.model).derivs, 4, prob.N, 1.0, 1e-12, 100)
    z0 = prob.initial_guess(10.0)
    res = built.solve(z0, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt)
    np.testing.assert_array_equal(res.iterates[0, 0::3], z0[0::3])
    np.testing.assert_array_equal(res.iterates[0, 1::3], z0[1::3])
    np.testing.assert_allclose(res.z, ip.z, rtol=0, atol=1e-6)


def test_ipopt_in_the_loop_plans_like_newton():
    a, b = run_scenario(convex_scenario("ipopt")), run_scenario(convex_scenario("newton"))
    assert a.status == b.status == "ok", (a.reason, b.reason)
    np.testing.assert_allclose(a.arrays["x_plan"], b.arrays["x_plan"], atol=1e-8, rtol=0)
    np.testing.assert_allclose(a.arrays["u_plan"], b.arrays["u_plan"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(a.arrays["x_realized"], b.arrays["x_realized"], atol=1e-8)
    assert np.all(a.arrays["solver_status"] == SolverStatus.CONVERGED)
    its = a.arrays["solver_iterations"]
    assert np.all(its >= 1)
    gn = a.arrays["grad_norm"]  # (H, ipopt_max_iter + 1), NaN after each horizon's last
    assert gn.shape[1] == 101
    for h in range(gn.shape[0]):
        k = int(its[h])
        assert np.all(np.isfinite(gn[h, :k + 1])) and np.all(np.isnan(gn[h, k + 1:]))
        assert gn[h, k] < 1e-8


def test_ipopt_is_built_once_per_process_and_problem_kind(monkeypatch):
    builds = []
    real = ipopt.IpoptHorizon.__init__

    def counting(self, *args, **kw):
        builds.append(args[2])  # N
        real(self, *args, **kw)

    monkeypatch.setattr(ipopt, "_BUILT", {})
    monkeypatch.setattr(ipopt.IpoptHorizon, "__init__", counting)
    for _ in range(2):
        res = run_scenario(convex_scenario("ipopt", T=0.2))
        assert res.status == "ok"
    engine.solve_horizon(convex_horizon(N=6), "ipopt")
    assert builds == [6]  # one build for N = 6, reused by two scenarios and a solve


def test_without_casadi_the_method_is_refused_with_the_install_command(monkeypatch):
    cfg = convex_scenario("ipopt")
    prob = convex_horizon()
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi now fails
    monkeypatch.setattr(ipopt, "_BUILT", {})
    assert not ipopt.available()
    with pytest.raises(ValueError, match=r"solver.method: 'ipopt' needs CasADi.*"
                                         r"pip install 'fptmpc\[ipopt\]'"):
        config_replace(paper_scenario("fast-loose-sharp"), {"solver.method": "ipopt"})
    with pytest.raises(ipopt.IpoptUnavailable, match=r"pip install 'fptmpc\[ipopt\]'"):
        engine.HorizonSolver(prob, "ipopt")
    res = run_scenario(cfg)  # a config made where CasADi was present: recorded, not raised
    assert res.status == "failed" and HINT in res.reason


@pytest.mark.slow
@pytest.mark.subprocess
def test_cli_without_casadi_prints_the_install_command_not_a_traceback(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nname = "s"\n[base]\nT = 0.1\nsolver.method = "ipopt"\n')
    code = textwrap.dedent(f"""
        import sys
        sys.modules["casadi"] = None
        from fptmpc.cli import main
        sys.exit(main(["run", {str(study)!r}, "-o", {str(tmp_path / "s.h5")!r}]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode != 0
    assert HINT in out.stderr + out.stdout
    assert "Traceback" not in out.stderr + out.stdout


@njit(cache=False, nogil=True)
def _math_pendulum_derivs(x, v, u, th):
    s, c = math.sin(x), math.cos(x)  # math functions cannot take CasADi symbols
    return (-th[0] * s + u, -th[0] * c, 0.0, 1.0, th[0] * s, 0.0, 0.0, 0.0, 0.0, 0.0)


class MathPendulum(engine.Plant):
    derivs = staticmethod(_math_pendulum_derivs)

    def __init__(self, g_over_l: float = 9.81) -> None:
        super().__init__(g_over_l=g_over_l)


def test_a_plant_casadi_cannot_trace_is_refused_by_name():
    prob = engine.HorizonProblem(model=MathPendulum(), cost=engine.TamedPowerCost(), dt=0.05,
                                 x_init=(0.0, 0.0), x_nominal=np.zeros(4))
    with pytest.raises(ValueError, match=r"generator plant: its derivs \(.*"
                                         r"_math_pendulum_derivs\) cannot be evaluated on "
                                         r"CasADi symbols"):
        engine.HorizonSolver(prob, "ipopt")


@pytest.mark.parametrize("text,params", [
    ("(-k*x - l*x**3 - b*v + u)/m", {"m": 0.9, "k": 90.0, "l": 0.4, "b": 0.7}),
    ("-(g/L)*sin(x) - c*v + u/(m*L**2)", {"g": 9.81, "L": 0.5, "c": 0.2, "m": 1.0}),
    ("u*exp(-0.1*x) - k*sqrt(1 + x**2) + tanh(v) - abs(v)*v + min(x, 0.5) - max(v, -1)"
     " + atan2(x, 2.0) - k*log(1 + x**2) - sign(v)*0.01 + pi*cosh(0.1*x)", {"k": 5.0}),
])
@pytest.mark.slow
def test_ipopt_solves_expression_plants_built_from_their_expression(text, params):
    """An expression plant's f reaches CasADi from its validated expression (its numba
    body cannot be traced); IPOPT's answer is checked by the engine's own ∇Φ and J."""
    plant = engine.ExpressionPlant(text, params=params)
    prob = engine.HorizonProblem(model=plant, cost=engine.TamedPowerCost(), dt=0.05,
                                 x_init=(0.0, 0.02), x_nominal=[0.1, 0.2, 0.3, 0.2])
    ip = engine.solve_horizon(prob, "ipopt", tol=1e-10)
    assert ip.converged and ip.is_minimum, (ip.message, ip.detail)
    assert np.linalg.norm(prob.gradient(ip.z)) < 1e-10
    ev = np.linalg.eigvalsh(prob.jacobian(ip.z))
    assert (int(np.sum(ev > 0)), int(np.sum(ev < 0))) == (8, 4)


@pytest.mark.slow
def test_ipopt_converged_means_the_engines_tolerance_was_met():
    """IPOPT stops by its own scaled criteria; "converged" needs ‖∇Φ‖ < tol as well, else
    the status is tolerance_not_met with both in ``detail``; inertia is always given."""
    seen = set()
    for h in random_horizons(40, seed=11, N=(6, 40)):
        prob = h.problem
        sol = engine.solve_horizon(prob, "ipopt", tol=1e-10)
        g = float(np.linalg.norm(prob.gradient(sol.z)))
        seen.add(sol.message)
        if np.all(np.isfinite(sol.z)):
            assert sol.inertia is not None
        if sol.converged:
            assert g < 1e-10 and sol.is_minimum
        if sol.message == "tolerance_not_met":
            assert g >= 1e-10 and "but ‖∇Φ‖ =" in sol.detail and "tol = 1e-10" in sol.detail
    assert "converged" in seen


def test_a_horizon_the_solver_gives_up_on_fails_the_scenario():
    """IPOPT's other returns (here Diverging_Iterates from u = 1e60) are solver_failed;
    a scenario with such a horizon is failed with the horizon named, not ok."""
    cfg = config_replace(paper_scenario("fast-loose-sharp"), {
        "T": 0.2, "solver.method": "ipopt", "solver.u_ini": 1e60, "cost.kind": "power"})
    res = run_scenario(cfg)
    assert res.status == "failed"
    assert res.reason.startswith("horizon 0 (t = 0 s): the ipopt solver failed") and \
        "solver_failed" in res.reason
