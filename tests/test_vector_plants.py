"""Plants with d coordinates (engine.vector_plants): expression lists, the generated
vf/vderivs/affine against finite differences and CasADi, TwoLinkArm against its textbook
form, the hand-written route, the refusals, and d = 1 staying today's plant."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from numba import njit

from fptmpc import engine
from fptmpc.engine import registry
from fptmpc.engine.fields import ConfigError
from fptmpc.engine.vector_plants import VectorPlant, vector_partials

PENDULUM = "-(g/l)*sin(x) - c*v + u/(m*l**2)"
PEND_PARAMS = {"g": 9.81, "l": 0.5, "c": 0.2, "m": 1.0}


def random_plant(d: int, seed: int, affine: bool = True) -> engine.VectorPlant:
    """A random fully actuated plant: springs, cross-coupling through sin/cos and
    products, damping, and inputs scaled by a configuration-dependent gain."""
    rng = np.random.default_rng(seed)
    q = [f"q{i + 1}" for i in range(d)]
    params, f = {}, []
    for i in range(d):
        j, k = (i + 1) % d, (i + 2) % d
        for n in ("k", "c", "s", "b", "g"):
            params[f"{n}{i + 1}"] = float(np.round(rng.uniform(0.2, 2.0), 3))
        gain = f"(1 + 0.3*cos({q[j]}))"
        u = f"u{i + 1}*{gain}" if affine or i else f"tanh(u{i + 1})*{gain}"
        f.append(f"-k{i + 1}*{q[i]} + c{i + 1}*sin({q[j]} - {q[i]})*{q[k]}_dot "
                 f"- s{i + 1}*{q[i]}*{q[j]}**2 - b{i + 1}*{q[i]}_dot*cos({q[k]}) "
                 f"+ 0.1*{q[j]}_dot*{q[k]}_dot + {u}/g{i + 1}")
    return engine.ExpressionPlant(f=f, coords=q, inputs=[f"u{i + 1}" for i in range(d)],
                                  params=params)


@pytest.mark.parametrize("d", [2, 3, 6])
def test_random_plants_match_finite_differences(d):
    plant = random_plant(d, seed=d)
    assert plant.d == d and plant.coords == tuple(f"q{i + 1}" for i in range(d))
    assert plant.is_affine and hasattr(plant, "affine")
    assert engine.check_derivatives(plant) < 1e-6
    # every entry of every output is written (the caller's arrays start as NaN)
    p = vector_partials(plant, np.full(d, 0.3), np.full(d, -0.2), np.full(d, 0.5),
                        np.linspace(-1, 1, d))
    assert all(np.isfinite(a).all() for a in p.values())
    # symmetric blocks are symmetric
    for blk in ("Hqq", "Hvv", "Huu"):
        np.testing.assert_array_equal(p[blk], p[blk].T)


def test_a_plant_not_affine_in_u_has_no_affine():
    plant = random_plant(2, seed=5, affine=False)
    assert plant.is_affine is False
    assert not hasattr(plant, "affine")
    assert engine.check_derivatives(plant) < 1e-6
    # abs(u) has a zero second derivative away from 0 but is not affine
    kinky = engine.ExpressionPlant(f=["abs(u1) - q1", "u2 - q2"], params={})
    assert kinky.is_affine is False


def test_the_value_is_printed_as_written_and_the_affine_split_is_exact():
    plant = random_plant(3, seed=1)
    q, v, u = np.array([0.1, -0.4, 0.7]), np.array([0.2, 0.3, -0.5]), np.array([1., 2., 3.])
    a, B = np.empty(3), np.empty((3, 3))
    type(plant).affine(q, v, plant.theta, a, B)
    np.testing.assert_allclose(a + B @ u, plant.f(q, v, u), rtol=1e-13)
    np.testing.assert_array_equal(B, plant.partials(q, v, u)["Fu"])


def test_two_link_arm_is_its_textbook_equation():
    arm = engine.TwoLinkArm(m2=1.5, b1=0.2)
    P = arm.params
    assert arm.d == 2 and arm.coords == ("q1", "q2") and arm.inputs == ("tau1", "tau2")
    assert arm.units["q1"] == "rad" and arm.units["q2_dot"] == "rad/s"
    assert arm.units["tau1"] == "N m" and arm.units["I1"] == "kg m^2"
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v, tau = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 2)
        c2 = np.cos(q[1])
        M = np.array([
            [P["I1"] + P["I2"] + P["m1"] * P["lc1"] ** 2
             + P["m2"] * (P["l1"] ** 2 + P["lc2"] ** 2 + 2 * P["l1"] * P["lc2"] * c2),
             P["I2"] + P["m2"] * (P["lc2"] ** 2 + P["l1"] * P["lc2"] * c2)],
            [0.0, P["I2"] + P["m2"] * P["lc2"] ** 2]])
        M[1, 0] = M[0, 1]
        h = P["m2"] * P["l1"] * P["lc2"] * np.sin(q[1])
        C = np.array([[-h * v[1], -h * (v[0] + v[1])], [h * v[0], 0.0]])
        g12 = P["m2"] * P["lc2"] * P["g"] * np.cos(q[0] + q[1])
        G = np.array([(P["m1"] * P["lc1"] + P["m2"] * P["l1"]) * P["g"] * np.cos(q[0]) + g12,
                      g12])
        D = np.diag([P["b1"], P["b2"]])
        want = np.linalg.solve(M, tau - C @ v - G - D @ v)
        np.testing.assert_allclose(arm.f(q, v, tau), want, rtol=1e-12, atol=1e-12)
        a, B = np.empty(2), np.empty((2, 2))
        engine.TwoLinkArm.affine(q, v, arm.theta, a, B)
        np.testing.assert_allclose(B, np.linalg.inv(M), rtol=1e-12)
    assert engine.check_derivatives(arm) < 1e-6
    # the symbolic affinity test agrees with what the class declares
    assert engine.TwoLinkArm._vector_module().IS_AFFINE is True
    assert registry.plant_class("arm2") is engine.TwoLinkArm


def test_two_link_arm_partials_equal_casadi_automatic_derivatives():
    ca = pytest.importorskip("casadi")
    arm = engine.TwoLinkArm(lc1=0.4, I2=0.2, g=9.0)
    P = arm.params
    q, v, u, lam = (ca.SX.sym(n, 2) for n in ("q", "v", "u", "lam"))
    c2 = ca.cos(q[1])
    m11 = P["I1"] + P["I2"] + P["m1"] * P["lc1"] ** 2 \
        + P["m2"] * (P["l1"] ** 2 + P["lc2"] ** 2 + 2 * P["l1"] * P["lc2"] * c2)
    m12 = P["I2"] + P["m2"] * (P["lc2"] ** 2 + P["l1"] * P["lc2"] * c2)
    m22 = P["I2"] + P["m2"] * P["lc2"] ** 2
    h = P["m2"] * P["l1"] * P["lc2"] * ca.sin(q[1])
    g12 = P["m2"] * P["lc2"] * P["g"] * ca.cos(q[0] + q[1])
    r1 = u[0] + h * (2 * v[0] * v[1] + v[1] ** 2) \
        - (P["m1"] * P["lc1"] + P["m2"] * P["l1"]) * P["g"] * ca.cos(q[0]) - g12 - P["b1"] * v[0]
    r2 = u[1] - h * v[0] ** 2 - g12 - P["b2"] * v[1]
    det = m11 * m22 - m12 ** 2
    f = ca.vertcat((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)
    z = ca.vertcat(q, v, u)
    jac = ca.jacobian(f, z)
    hess = ca.hessian(ca.dot(lam, f), z)[0]
    fun = ca.Function("arm", [q, v, u, lam], [f, jac, hess])
    rng = np.random.default_rng(7)
    for _ in range(5):
        qq, vv, uu, ll = (rng.uniform(-2, 2, 2) for _ in range(4))
        F, J, H = (np.array(t) for t in fun(qq, vv, uu, ll))
        p = arm.partials(qq, vv, uu, ll)
        np.testing.assert_allclose(p["F"], F.ravel(), rtol=1e-11, atol=1e-11)
        got_j = np.hstack([p["Fq"], p["Fv"], p["Fu"]])
        np.testing.assert_allclose(got_j, J, rtol=1e-10, atol=1e-10)
        blocks = {"qq": (0, 0), "qv": (0, 1), "qu": (0, 2), "vv": (1, 1), "vu": (1, 2),
                  "uu": (2, 2)}
        for name, (a, b) in blocks.items():
            np.testing.assert_allclose(p[f"H{name}"], H[2 * a:2 * a + 2, 2 * b:2 * b + 2],
                                       rtol=1e-10, atol=1e-10, err_msg=name)


# ----------------------------------------------------------------------------- hand-written


@njit(cache=False, nogil=True)
def _chain_vf(q, v, u, th, F):
    k, c, m = th[0], th[1], th[2]       # two masses, springs to the wall and between them
    F[0] = (-k * q[0] + c * (q[1] - q[0]) - 0.1 * v[0] + u[0]) / m
    F[1] = (-k * q[1] - c * (q[1] - q[0]) - 0.1 * v[1] + u[1]) / m


@njit(cache=False, nogil=True)
def _chain_vderivs(q, v, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
    k, c, m = th[0], th[1], th[2]
    _chain_vf(q, v, u, th, F)
    Fq[0, 0], Fq[0, 1] = (-k - c) / m, c / m
    Fq[1, 0], Fq[1, 1] = c / m, (-k - c) / m
    for i in range(2):
        for j in range(2):
            Fv[i, j] = -0.1 / m if i == j else 0.0
            Fu[i, j] = 1.0 / m if i == j else 0.0
    for H in (Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
        H[:, :] = 0.0


@njit(cache=False, nogil=True)
def _chain_affine(q, v, th, a, B):
    _chain_vf(q, v, np.zeros(2), th, a)
    B[:, :] = 0.0
    B[0, 0] = B[1, 1] = 1.0 / th[2]


class MassChain(VectorPlant):
    COORDS = ("x1", "x2")
    INPUTS = ("F1", "F2")
    UNITS = {"x1": "m", "x2": "m", "F1": "N", "F2": "N"}
    PARAMS = (engine.Param("k", 4.0, "N/m", "spring to the wall"),
              engine.Param("c", 1.0, "N/m", "coupling spring"),
              engine.Param("m", 2.0, "kg", "mass", lo=0.0, lo_open=True))
    vf = staticmethod(_chain_vf)
    vderivs = staticmethod(_chain_vderivs)
    affine = staticmethod(_chain_affine)
    is_affine = True


@pytest.mark.slow
def test_a_hand_written_plant_registers_and_checks():
    engine.register_plant("chain2", MassChain)
    try:
        plant = registry.plant_class("chain2").from_config({"k": 3.0})
        assert plant.d == 2 and plant.params == {"k": 3.0, "c": 1.0, "m": 2.0}
        assert plant.units == {"x1": "m", "x1_dot": "m/s", "x2": "m", "x2_dot": "m/s",
                               "F1": "N", "F2": "N", "k": "N/m", "c": "N/m", "m": "kg"}
        assert engine.check_derivatives(plant) < 1e-8
    finally:
        engine.unregister_plant("chain2")


def test_hand_written_plants_missing_kernels_or_inputs_are_refused():
    class NoDerivs(VectorPlant):
        COORDS, INPUTS = ("a", "b"), ("u1", "u2")
        vf = staticmethod(_chain_vf)

    with pytest.raises(ConfigError, match="no jitted vderivs"):
        engine.register_plant("noderivs", NoDerivs)

    class Under(MassChain):
        INPUTS = ("F1",)

    with pytest.raises(ConfigError, match="underactuated plants are not supported"):
        engine.register_plant("under", Under)


# ----------------------------------------------------------------------------- refusals


TWO = ["-q1 + u1", "-q2 + q1_dot + u2"]


@pytest.mark.parametrize("kwargs, path, message", [
    ({"f": TWO, "inputs": ["u1"]}, "inputs", "underactuated plants are not supported"),
    ({"f": TWO, "coords": ["q1", "q2", "q3"]}, "coords", "3 coordinates .* f has 2 expressions"),
    ({"f": ["-q1 + u1 + k", "-q2 + u2"]}, "f[0]", "unknown name 'k'"),
    ({"f": ["-q1 + u1 + q3_dot", "-q2 + u2"]}, "f[0]", "'q3' has no expression in f"),
    ({"f": TWO, "coords": ["q1", "q1"]}, "coords", "'q1' is used twice"),
    ({"f": TWO, "inputs": ["q1", "u2"]}, "inputs", "'q1' is used twice"),
    ({"f": TWO, "params": {"u1": 1.0}}, "u1", "'u1' is used twice"),
    ({"f": ["-q1", "-q2 + u2 + u1"], "inputs": ["u1", "u2", "u3"]}, "inputs", "3 inputs"),
    ({"f": ["-q1 + u1", "-q2"]}, "inputs", "'u2' is used by no expression"),
    ({"f": TWO, "units": {"q1_dot": "m/s"}}, "units.q1_dot", "coordinate's unit per second"),
    ({"f": TWO, "units": {"zz": "m"}}, "units.zz", "neither a coordinate"),
    ({"f": TWO, "coords": ["sin", "q2"]}, "coords", "'sin' is a function"),
    ({"f": ["-q1 + u1", "-q2 +* u2"]}, "f[1]", "not a valid expression"),
    ({"f": ["q1 + u1", 3]}, "f", "expression 1 is not a string"),
    ({"f": ["x + u"], "coords": ["q"]}, "coords", "written in x, v, u"),
])
def test_bad_vector_plants_are_refused_naming_the_field(kwargs, path, message):
    with pytest.raises(ConfigError, match=message) as err:
        engine.ExpressionPlant(**kwargs)
    assert err.value.path == path
    assert "\n" not in str(err.value)


# ----------------------------------------------------------------------------- d = 1


def test_one_coordinate_is_todays_plant():
    scalar = engine.ExpressionPlant(PENDULUM, params=PEND_PARAMS)
    listed = engine.ExpressionPlant([PENDULUM], params=PEND_PARAMS, coords=["x"],
                                    inputs=["u"])
    assert type(listed) is type(scalar) and isinstance(listed, engine.ExpressionPlant)
    assert scalar.d == 1 and scalar.coords == ("x",) and scalar.inputs == ("u",)
    assert set(scalar.units) == {"x", "v", "u", "c", "g", "l", "m"}
    assert engine.Duffing().d == 1 and engine.Duffing().coords == ("x",)
    # the d-coordinate kernels of a d = 1 plant agree with its derivs
    x, v, u, lam = 0.3, -0.7, 1.2, 0.8
    p = scalar.partials(x, v, u)
    vp = vector_partials(scalar, [x], [v], [u], [lam])
    np.testing.assert_allclose([vp["F"][0], vp["Fq"][0, 0], vp["Fv"][0, 0], vp["Fu"][0, 0]],
                               p[:4], rtol=1e-14)
    np.testing.assert_allclose([vp[n][0, 0] for n in ("Hqq", "Hqv", "Hqu", "Hvv", "Hvu",
                                                      "Huu")],
                               [lam * t for t in p[4:]], rtol=1e-14, atol=1e-300)
    assert scalar.is_affine


def test_from_config_takes_coords_and_inputs_and_plants_pickle():
    cls = registry.plant_class("expression")
    plant = cls.from_config({"k": 2.0}, ["-k*a + f1", "-b + a_dot + f2"], {"a": "rad"},
                            coords=["a", "b"], inputs=["f1", "f2"])
    assert plant.d == 2 and plant.kind == "expression" and plant.units["a_dot"] == "rad/s"
    again = pickle.loads(pickle.dumps(plant))
    assert type(again) is type(plant) and again.params == plant.params
    assert again.units == plant.units
    np.testing.assert_array_equal(again.f([1, 2], [3, 4], [5, 6]), [3.0, 7.0])
    with pytest.raises(ConfigError) as err:
        type(plant).check_start(plant, "exact", [np.inf, 0.0], 0.0, 0.0)
    assert err.value.path == "exact.f"


@pytest.mark.slow
def test_a_second_process_loads_the_kernels_without_sympy(tmp_path):
    code = textwrap.dedent("""
        import sys
        from fptmpc import engine
        p = engine.ExpressionPlant(f=["-q1 + 0.25*sin(q2) + u1", "-q2*q1_dot + u2"])
        print(p.f([0.1, 0.2], [0.3, 0.4], [1.0, 1.0]).tolist(), "sympy" in sys.modules)
    """)
    env = dict(os.environ, FPTMPC_CACHE_DIR=str(tmp_path))
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True).stdout.split()
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                            text=True, check=True).stdout.split()
    assert first[-1] == "True" and second[-1] == "False"
    assert first[:-1] == second[:-1]


@pytest.mark.slow
def test_a_scenario_and_a_study_of_a_plant_with_several_coordinates_run():
    """A d = 2 config runs end to end: run_scenario and simulate give the d > 1 result
    layout, and a study file of it expands (its scenarios run as any other)."""
    from fptmpc.studies.spec import parse_study

    arm = {f"{role}.kind": "arm2" for role in ("exact", "approximate", "generator")}
    cfg = engine.config_replace(engine.ScenarioConfig(), {**arm, "q0": [0.0, 0.0],
                                                          "v0": [0.0, 0.0], "T": 0.1})
    assert cfg.d == 2
    res = engine.run_scenario(cfg)
    assert res.status == "ok", res.reason
    assert res.arrays["x_realized"].shape == (101, 2)
    assert engine.simulate(cfg).status == "ok"
    text = "[study]\nname = 'a'\n[base]\nT = 0.1\n" + "".join(
        f"{k} = \"arm2\"\n" for k in arm)
    scenarios = parse_study(text, source="arm.toml").expand()
    assert [s.config.d for s in scenarios] == [2]
    assert engine.run_scenario(scenarios[0].config).status == "ok"
