"""∇Φ and J against central finite differences; plant partials against differences."""

import textwrap

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.costs import PowerCost, TamedPowerCost

MODELS = {
    "duffing": engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7),
    "vanderpol": engine.VanDerPol(m=1.0, k=4.0, mu=1.5),
    # every partial non-zero, including the cross terms in u the built-ins lack
    "expression": engine.ExpressionPlant(
        "-k*sin(x) - b*v*(1 + x**2) + u*(1 + 0.1*cos(x + v)) + 0.05*u**2*v",
        params={"k": 20.0, "b": 0.8}),
}
COSTS = {
    "tamed": TamedPowerCost(A_x=0.1, alpha_x=6.0),
    "tamed-soft": TamedPowerCost(A_x=0.05, alpha_x=2.0, B_terminal=2.0),
    "power": PowerCost(A_x=0.1, alpha_x=2.0, A_u=1.0, alpha_u=3.0),
}


def _random_problem(model, cost, N, seed):
    rng = np.random.default_rng(seed)
    dt = 0.05
    xn = 0.4 * np.sin(5.0 * dt * np.arange(3, N + 1))
    prob = engine.HorizonProblem(model=model, cost=cost, dt=dt, x_init=(0.1, 0.13), x_nominal=xn)
    # keep |x^N − x| and |u| away from the softened-sign zone |e| < 1e-5 (docs/method.md §2.3)
    e = rng.uniform(0.02, 0.3, N - 2) * rng.choice([-1.0, 1.0], N - 2)
    u = rng.uniform(0.5, 8.0, N - 2) * rng.choice([-1.0, 1.0], N - 2)
    lam = rng.normal(0.0, 3.0, N - 2)
    return prob, prob.pack(xn - e, u, lam)


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("cost", list(COSTS))
@pytest.mark.parametrize("N", [6, 40])
@pytest.mark.slow
def test_gradient_and_jacobian_match_central_differences(model, cost, N):
    prob, z = _random_problem(MODELS[model], COSTS[cost], N, seed=N)
    g = prob.gradient(z)
    J = prob.jacobian(z)
    h = 1e-6
    eye = np.eye(z.size)
    g_fd = np.array([(prob.phi(z + h * e) - prob.phi(z - h * e)) / (2 * h) for e in eye])
    J_fd = np.array([(prob.gradient(z + h * e) - prob.gradient(z - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(g).max()))
    np.testing.assert_allclose(J, J_fd.T, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(J).max()))
    np.testing.assert_array_equal(J, J.T)


@pytest.mark.parametrize("N", [6, 40])
def test_jacobian_is_banded_with_half_bandwidth_8(N):
    prob, z = _random_problem(MODELS["vanderpol"], COSTS["tamed"], N, seed=3)
    J = prob.jacobian(z)
    i, j = np.nonzero(J)
    assert np.max(np.abs(i - j)) <= engine.BANDWIDTH
    assert np.max(np.abs(i - j)) == engine.BANDWIDTH  # the λ_i – x_i coupling


@pytest.mark.slow
@pytest.mark.parametrize("model", list(MODELS))
def test_plant_partials_match_differences(model):
    assert engine.check_derivatives(MODELS[model]) < 1e-7


def test_check_derivatives_detects_a_wrong_partial():
    from numba import njit

    @njit
    def wrong(x, v, u, th):  # f_x off by a factor 2
        return (-th[0] * x + u, -2.0 * th[0], 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    class Wrong(engine.Plant):
        derivs = staticmethod(wrong)

    assert engine.check_derivatives(Wrong(k=3.0)) > 0.5


def test_cost_derivatives_match_exact_outside_softened_zone():
    for cost in COSTS.values():
        for e in (-0.7, -0.02, 3e-5, 0.01, 0.25, 4.0):
            h0, h1, h2 = cost.tracking(e)
            d = 1e-7 * max(1.0, abs(e))
            hp, hm = cost.tracking(e + d)[0], cost.tracking(e - d)[0]
            assert h1 == pytest.approx((hp - hm) / (2 * d), rel=1e-5, abs=1e-9)
            assert h2 == pytest.approx(
                (cost.tracking(e + d)[1] - cost.tracking(e - d)[1]) / (2 * d), rel=1e-5, abs=1e-6
            )


def test_softened_second_derivative_is_zero_at_zero_for_alpha_2():
    # docs/method.md §2.3: by design the softened h''(0) = 0 while the exact value is 2M/A²
    assert TamedPowerCost(A_x=0.1, alpha_x=2.0).tracking(0.0)[2] == 0.0
    assert TamedPowerCost(A_x=0.1, alpha_x=2.0).tracking(1e-3)[2] == pytest.approx(2.0, rel=1e-3)


@pytest.mark.slow
def test_a_new_plant_is_one_small_class_and_the_horizon_kernels_are_generic():
    # the example of the engine.models docstring, run through the generic horizon code
    namespace: dict = {}
    doc = engine.models.__doc__
    start = doc.rindex("\n", 0, doc.index("from numba import njit")) + 1
    code = textwrap.dedent(doc[start: doc.index("``engine.check_derivatives")])
    exec(compile(code, "engine.models docstring", "exec"), namespace)
    pendulum = namespace["Pendulum"](g_over_l=9.81, c=0.3)
    assert engine.check_derivatives(pendulum) < 1e-7
    prob, z = _random_problem(pendulum, COSTS["tamed"], 12, seed=9)
    h = 1e-6
    eye = np.eye(z.size)
    J_fd = np.array([(prob.gradient(z + h * e) - prob.gradient(z - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(prob.jacobian(z), J_fd.T, rtol=1e-6, atol=1e-6)
    sol = engine.solve_horizon(prob, method="newton", z0=prob.initial_guess(0.0))
    assert np.linalg.norm(prob.gradient(sol.z)) < 1e-9


# ------------------------------------------------------------------ expression plants

#: name -> (expression, parameters, sampler of (P, 3) points (x, v, u))
def _box(lo, hi):
    return lambda rng, n: rng.uniform(lo, hi, size=(n, 3))


def _away_from_kinks(rng, n):
    pts = []
    while len(pts) < n:
        x, v, u = rng.uniform(-2.0, 2.0, 3)
        if min(abs(x), abs(v), abs(u), abs(x - 0.5 * v), abs(u - v)) > 0.1:
            pts.append((x, v, u))
    return np.array(pts)


def _positive_x(rng, n):
    pts = rng.uniform(-2.0, 2.0, size=(n, 3))
    pts[:, 0] = rng.uniform(0.2, 2.0, n)
    return pts


EXPRESSIONS = {
    "polynomial": ("a*x**3 - b*x*v**2 + c*u*x**2 + u - 0.5*u**2*v",
                   {"a": 1.3, "b": 0.7, "c": -0.4}, _box(-2.0, 2.0)),
    "trigonometric": ("-(g/l)*sin(x) - c*v*cos(x)**2 + u/(m*l**2) + tan(0.3*v)*u",
                      {"g": 9.81, "l": 0.5, "c": 0.2, "m": 1.1}, _box(-2.0, 2.0)),
    "exponential": ("-k*x*exp(-a*v**2) + u*exp(0.1*x) - log(1 + x**2) + 2**(0.3*v*u)",
                    {"k": 3.0, "a": 0.5}, _box(-2.0, 2.0)),
    "product-in-u": ("u*cos(x) - b*v + 0.5*u**2*sin(v) + sqrt(1 + u**2*x**2)",
                     {"b": 0.3}, _box(-2.0, 2.0)),
    "abs-sign-min-max": ("-k*abs(x)*x - b*sign(v)*v**2 + u*abs(u) + max(x, 0.5*v)*u "
                         "- min(u, v)", {"k": 2.0, "b": 0.4}, _away_from_kinks),
    "inverse-and-hyperbolic": ("asin(0.3*x)*u + acos(0.2*v) + atan(x*u) + atan2(x, 2 + v**2)"
                               " + sinh(0.5*v) - cosh(0.2*x)*tanh(u) + x**v + pi*u",
                               {}, _positive_x),
}


@pytest.mark.parametrize("name", list(EXPRESSIONS))
@pytest.mark.slow
def test_generated_partials_match_central_differences(name):
    text, params, sample = EXPRESSIONS[name]
    plant = engine.ExpressionPlant(text, params=params)
    points = sample(np.random.default_rng(len(name)), 25)
    assert engine.check_derivatives(plant, points) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EXPRESSIONS))
def test_generated_partials_equal_the_tree_jets(name):
    """The SymPy kernel against the independent forward differentiation over the tree."""
    from fptmpc.engine.expression_tree import evaluate_partials, parse_expression

    text, params, sample = EXPRESSIONS[name]
    plant = engine.ExpressionPlant(text, params=params)
    expr = parse_expression(text)
    for x, v, u in sample(np.random.default_rng(7), 25):
        got = np.array(plant.partials(x, v, u))
        want = np.array(evaluate_partials(expr, x, v, u, plant.params))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert np.count_nonzero(want) >= 4


HAND_WRITTEN = [
    (engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7), "(-k*x - l*x**3 - b*v + u)/m"),
    (engine.VanDerPol(m=1.3, k=4.0, mu=1.5), "(-k*x + mu*(1 - x**2)*v + u)/m"),
]


@pytest.mark.parametrize("hand, text", HAND_WRITTEN, ids=["duffing", "vanderpol"])
def test_generated_partials_equal_the_hand_written_ones(hand, text):
    gen = engine.ExpressionPlant(text, params=hand.params)
    for x, v, u in np.random.default_rng(3).uniform(-3.0, 3.0, size=(50, 3)):
        np.testing.assert_allclose(gen.partials(x, v, u), hand.partials(x, v, u),
                                   rtol=1e-12, atol=1e-12)


def test_plant_derivs_are_one_function_per_expression():
    a = engine.ExpressionPlant("u - k*x", params={"k": 1.0})
    b = engine.ExpressionPlant("u-k*x", params={"k": 5.0})
    assert type(a).derivs is type(b).derivs is a.derivs is b.derivs
    assert a.partials(1.0, 0.0, 0.0)[0] == -1.0 and b.partials(1.0, 0.0, 0.0)[0] == -5.0


_PROBE = """
import json, sys
from fptmpc import engine
from fptmpc.engine import codegen
p = engine.ExpressionPlant({text!r}, params={{"k": 2.0, "c": 0.5}})
vals = p.partials(0.3, -0.2, 1.1)
print(json.dumps({{"module": p.derivs.py_func.__module__, "sympy": "sympy" in sys.modules,
                  "partials": vals}}))
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_kernel_is_the_same_in_every_process_and_later_ones_skip_sympy(tmp_path):
    import json
    import os
    import subprocess
    import sys

    text = "-k*sin(x)*exp(-c*v**2) + u*cos(x)**2 - c*v"
    runs = []
    for seed in ("1", "2", "3"):
        env = dict(os.environ, FPTMPC_CACHE_DIR=str(tmp_path / f"c{seed}"),
                   PYTHONHASHSEED=seed)
        if seed == "3":   # the third process reuses the second's cache directory
            env["FPTMPC_CACHE_DIR"] = str(tmp_path / "c2")
        out = subprocess.run([sys.executable, "-c", _PROBE.format(text=text)], env=env,
                             capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert runs[0]["module"] == runs[1]["module"] == runs[2]["module"]
    assert runs[0]["module"].startswith("fptmpc_plant_")
    assert runs[0]["partials"] == runs[1]["partials"] == runs[2]["partials"]
    assert runs[0]["sympy"] and runs[1]["sympy"]   # generated
    assert not runs[2]["sympy"]                     # loaded by the index, no SymPy
    files = sorted(p.name for p in (tmp_path / "c2").rglob("fptmpc_plant_*.py"))
    assert files == [runs[0]["module"] + ".py"]
